"""Play a reference SRB motion at any time, over any number of cycles.

Time t maps to a cycle index k = floor(t / T) and a phase psi = 2 pi (t - k T) / T
(T the cycle duration). Within a cycle, signals are interpolated linearly
between frames (orientations by slerp); each cycle is shifted by k times the
cycle displacement, so positions advance continuously across the wrap. Open
clips hold their first/last frame outside [0, T].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from srb_env.reference.srb_reference import ReferenceSRB
from srb_env.spatial import so3_exp, so3_log


@dataclass(frozen=True)
class ReferenceSample:
    """Reference SRB state at N query times (arrays lead with N).

    Attributes:
        phase_rad: (N,) phase psi in [0, 2 pi).
        cycle: (N,) cycle index k.
        com_pos_m, com_vel_mps: (N, 3).
        rot: (N, 3, 3) SRB orientation.
        ang_vel_radps: (N, 3) world frame.
        contact: (N, F) contact flags (of the nearest frame at or before t).
        foot_pos_m: (N, F, 3) foot ground positions.
        foot_yaw_rad: (N, F) foot headings.
    """

    phase_rad: np.ndarray
    cycle: np.ndarray
    com_pos_m: np.ndarray
    com_vel_mps: np.ndarray
    rot: np.ndarray
    ang_vel_radps: np.ndarray
    contact: np.ndarray
    foot_pos_m: np.ndarray
    foot_yaw_rad: np.ndarray


def sample_reference(ref: ReferenceSRB, time_s: np.ndarray | float) -> ReferenceSample:
    """Reference state at ``time_s`` (scalar or (N,)); see the module docstring."""
    t = np.atleast_1d(np.asarray(time_s, dtype=float))
    period = ref.duration_s
    if ref.loop:
        cycle = np.floor(t / period)
        local = t - cycle * period
    else:
        cycle = np.zeros_like(t)
        local = np.clip(t, 0.0, period)
    u = local / ref.dt_s
    i0 = np.minimum(np.floor(u).astype(int), ref.num_frames - 2)
    w = (u - i0)[:, None]
    i1 = i0 + 1

    def lerp(a: np.ndarray) -> np.ndarray:
        wb = w.reshape(-1, *([1] * (a.ndim - 1)))
        return (1 - wb) * a[i0] + wb * a[i1]

    shift = cycle[:, None] * ref.cycle_offset_m
    rot0 = ref.rot[i0]
    delta = so3_log(np.einsum("nji,njk->nik", rot0, ref.rot[i1]))
    return ReferenceSample(
        phase_rad=2 * np.pi * local / period % (2 * np.pi),
        cycle=cycle.astype(int),
        com_pos_m=lerp(ref.com_pos_m) + shift,
        com_vel_mps=lerp(ref.com_vel_mps),
        rot=rot0 @ so3_exp(w * delta),
        ang_vel_radps=lerp(ref.ang_vel_radps),
        contact=ref.contact[np.where(w[:, 0] > 1 - 1e-9, i1, i0)],
        foot_pos_m=lerp(ref.foot_pos_m) + shift[:, None, :],
        foot_yaw_rad=lerp(ref.foot_yaw_rad),
    )
