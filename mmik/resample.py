"""A rollout resampled at the output frame rate (MMIK solves one pose per output frame)."""

from __future__ import annotations

import dataclasses

import numpy as np

from srb_env.rollout_file import Rollout
from srb_env.spatial import so3_exp, so3_log


def resample_rollout(rollout: Rollout, dt_s: float) -> Rollout:
    """``rollout`` at times t_0, t_0 + dt_s, ... up to its last step.

    Vectors and angles (headings and phase unwrapped first) are interpolated linearly,
    orientations along the geodesic; contact flags, the push and the boxes' contacts are
    those of the step at or before each time (a push acts over its whole step). A rollout
    already at ``dt_s`` is returned as it is.

    Raises:
        ValueError: ``dt_s`` not positive, or a rollout whose times do not increase.
    """
    if not dt_s > 0:
        raise ValueError(f"output frame time must be > 0, got {dt_s}")
    t = rollout.time_s
    if len(t) > 1 and not (np.diff(t) > 0).all():
        raise ValueError("rollout times must increase")
    if len(t) == 1 or np.allclose(np.diff(t), dt_s, rtol=0, atol=1e-9):
        return rollout
    out_t = t[0] + np.arange(int(np.floor((t[-1] - t[0]) / dt_s + 1e-9)) + 1) * dt_s
    i0 = np.clip(np.searchsorted(t, out_t, side="right") - 1, 0, len(t) - 2)
    w = np.clip((out_t - t[i0]) / (t[i0 + 1] - t[i0]), 0.0, 1.0)
    at_or_before = np.where(w >= 1.0 - 1e-9, i0 + 1, i0)

    def lerp(a: np.ndarray) -> np.ndarray:
        wb = w.reshape(-1, *([1] * (a.ndim - 1)))
        return (1 - wb) * a[i0] + wb * a[i0 + 1]

    def slerp(rot: np.ndarray) -> np.ndarray:
        rot0 = rot[i0]
        step = so3_log(np.einsum("nji,njk->nik", rot0, rot[i0 + 1]))
        return rot0 @ so3_exp(w[:, None] * step)

    fields = {
        "time_s": out_t,
        "rot": slerp(rollout.rot),
        "tracking_rot": slerp(rollout.tracking_rot),
        "phase_rad": lerp(np.unwrap(rollout.phase_rad)) % (2 * np.pi),
        "foot_yaw_rad": lerp(np.unwrap(rollout.foot_yaw_rad, axis=0)),
        "contact": rollout.contact[at_or_before],
        "push_force_n": rollout.push_force_n[at_or_before],
        "push_point_m": rollout.push_point_m[at_or_before],
        "box_force_n": rollout.box_force_n[at_or_before],
        "hand_point_m": rollout.hand_point_m[at_or_before],
        "hands_on_box": rollout.hands_on_box[at_or_before],
        "box_penetration_m": rollout.box_penetration_m[at_or_before],
        "controller": rollout.controller[at_or_before],
        "blend_weight": lerp(rollout.blend_weight),
    }
    # each clip's time between steps of the same controllers, else the step's at or before
    same = (rollout.controller[i0] == rollout.controller[i0 + 1]).all(axis=1)
    fields["clip_time_s"] = np.where(
        same[:, None], lerp(rollout.clip_time_s), rollout.clip_time_s[at_or_before]
    )
    for name in (
        "reference_time_s",
        "com_pos_m",
        "lin_vel_mps",
        "ang_vel_radps",
        "foot_pos_m",
        "contact_points_m",
        "contact_force_n",
        "tracking_com_pos_m",
        "box_center_m",
    ):
        fields[name] = lerp(getattr(rollout, name))
    return dataclasses.replace(rollout, meta={**rollout.meta, "dt_s": dt_s}, **fields)
