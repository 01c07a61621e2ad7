"""Play a reference SRB motion at any time, over any number of cycles.

Time t maps to a cycle index k = floor(t / T) and a phase psi = 2 pi (t - k T) / T
(T the cycle duration). Within a cycle, signals are interpolated linearly
between frames (orientations by slerp, ``R_i exp(w log(R_i^T R_{i+1}))``); cycle k is
moved by the k-th power of the cycle's rigid motion x -> Rz(theta) x + d
(:func:`cycle_transform`; a translation by k d for a straight clip), so positions,
headings and velocities go on continuously across the wrap, along the arc of a turning
clip. Open clips hold their first/last frame outside [0, T].

One compiled kernel, :func:`sample_track`, evaluates one time; :func:`sample_reference`
runs it over many times (mmik, plots), the simulation's
:class:`srb_env.sim.reference_clock.ReferenceClock` once per QP step, both on the
clip's :class:`PlaybackTable`, built once per reference. :func:`locate_many` places
times between the frames of any clip (the full-body clip of ``mmik`` too).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit, types

from srb_env.compiled import inner_kernel
from srb_env.reference.srb_reference import ReferenceSRB
from srb_env.spatial import mat3_mul, so3_exp_one, so3_log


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


class PlaybackTable(NamedTuple):
    """A reference laid out for the compiled playback (:func:`sample_track`): the record
    every kernel that reads the reference takes.

    Attributes:
        dt_s, period_s, loop: frame time, period T (the clip's duration), loop flag.
        linear: (T, 9 + 4F) the linearly interpolated signals side by side: COM position
            (0:3), COM velocity (3:6), angular velocity (6:9), foot positions
            (9:9 + 3F), foot headings (last F).
        rot: (T, 3, 3) orientations; deltas: (T - 1, 3) ``log(R_i^T R_{i+1})``.
        cycle_offset_m: (3,) translation d of one cycle.
        cycle_yaw_rad: turn theta of one cycle about world z.
        contact: (T, F) contact flags per frame.
        foot_pos_m: (T, F, 3) foot ground positions per frame (read at touch-downs).
        foot_yaw_rad: (T, F) foot headings per frame.
    """

    dt_s: float
    period_s: float
    loop: bool
    linear: np.ndarray
    rot: np.ndarray
    deltas: np.ndarray
    cycle_offset_m: np.ndarray
    cycle_yaw_rad: float
    contact: np.ndarray
    foot_pos_m: np.ndarray
    foot_yaw_rad: np.ndarray


@functools.lru_cache(maxsize=16)
def playback_table(ref: ReferenceSRB) -> PlaybackTable:
    """The reference's :class:`PlaybackTable` (computed once per reference object)."""
    n, n_feet = ref.num_frames, ref.foot_pos_m.shape[1]
    linear = np.concatenate(
        [
            ref.com_pos_m,
            ref.com_vel_mps,
            ref.ang_vel_radps,
            ref.foot_pos_m.reshape(n, 3 * n_feet),
            ref.foot_yaw_rad,
        ],
        axis=1,
    )
    deltas = so3_log(np.einsum("nji,njk->nik", ref.rot[:-1], ref.rot[1:]))
    table = PlaybackTable(
        float(ref.dt_s),
        float(ref.duration_s),
        bool(ref.loop),
        linear,
        np.ascontiguousarray(ref.rot, dtype=float),
        deltas,
        np.ascontiguousarray(ref.cycle_offset_m, dtype=float),
        float(ref.cycle_yaw_rad),
        np.ascontiguousarray(ref.contact, dtype=bool),
        np.ascontiguousarray(ref.foot_pos_m, dtype=float),
        np.ascontiguousarray(ref.foot_yaw_rad, dtype=float),
    )
    for arr in table[3:]:
        if isinstance(arr, np.ndarray):
            arr.setflags(write=False)
    return table


def sample_reference(ref: ReferenceSRB, time_s: np.ndarray | float) -> ReferenceSample:
    """Reference state at ``time_s`` (scalar or (N,)); see the module docstring."""
    t = np.atleast_1d(np.asarray(time_s, dtype=float))
    table = playback_table(ref)
    rows, rot, frames, phase, cycle = sample_many(t, table)
    n, n_feet = len(t), table.foot_yaw_rad.shape[1]
    feet_end = 9 + 3 * n_feet
    return ReferenceSample(
        phase_rad=phase,
        cycle=cycle,
        com_pos_m=rows[:, 0:3],
        com_vel_mps=rows[:, 3:6],
        rot=rot,
        ang_vel_radps=rows[:, 6:9],
        contact=table.contact[frames],
        foot_pos_m=rows[:, 9:feet_end].reshape(n, n_feet, 3),
        foot_yaw_rad=rows[:, feet_end:],
    )


@inner_kernel
def locate(
    tau_s: float, dt_s: float, period_s: float, loop: bool, n_frames: int
) -> tuple[int, float, float, float]:
    """(i0, w, cycle, local time) of reference time tau.

    A loop repeats every period (cycle = floor(tau / T), local time in [0, T)); an open clip
    holds its ends (local time clamped to [0, T], cycle 0). The time lies between frames
    i0 and i0 + 1 at weight w in [0, 1].
    """
    if loop:
        cycle = math.floor(tau_s / period_s)
        local = tau_s - cycle * period_s
    else:
        cycle, local = 0.0, min(max(tau_s, 0.0), period_s)
    u = local / dt_s
    i0 = min(math.floor(u), n_frames - 2)
    return i0, u - i0, float(cycle), local


@inner_kernel
def cycle_transform(
    cycle: float, yaw_rad: float, translation_m: np.ndarray
) -> tuple[float, float, float, float, float]:
    """The k-th power (k = ``cycle``, any integer) of x -> Rz(theta) x + d: (cos, sin) of
    k theta, the translation d_k (x, y) and k theta.

    d_k = sum_{j<k} Rz(j theta) d = sin(k theta / 2) / sin(theta / 2) Rz((k - 1) theta / 2) d
    (the geometric sum of the rotations; k d as theta -> 0), for negative k too.
    """
    half = 0.5 * yaw_rad
    scale = cycle if abs(math.sin(half)) < 1e-12 else math.sin(cycle * half) / math.sin(half)
    c, s = math.cos((cycle - 1.0) * half), math.sin((cycle - 1.0) * half)
    dx = scale * (c * translation_m[0] - s * translation_m[1])
    dy = scale * (s * translation_m[0] + c * translation_m[1])
    yaw = cycle * yaw_rad
    return math.cos(yaw), math.sin(yaw), dx, dy, yaw


@inner_kernel(  # one compile, not one per literal offset
    signature=types.none(types.Array(types.float64, 1, "C"), types.int64, *(types.float64,) * 4)
)
def _turn(row: np.ndarray, at: int, c: float, s: float, dx: float, dy: float) -> None:
    """Rotate the (x, y) of ``row[at:at + 2]`` by (c, s) and add (dx, dy), in place."""
    x, y = row[at], row[at + 1]
    row[at] = c * x - s * y + dx
    row[at + 1] = s * x + c * y + dy


@inner_kernel
def sample_track(tau_s: float, table: PlaybackTable) -> tuple[np.ndarray, np.ndarray, int, float]:
    """The reference at tau from its :class:`PlaybackTable`.

    Returns:
        row (9 + 4F,) of the table's ``linear`` signals moved by the cycle's rigid motion
        (positions turned and shifted, velocities turned, headings advanced); rotation
        (3, 3) ``Rz(k theta) R_i0 exp(w delta_i0)``; the frame
        whose contact flags hold at tau (i0, or i0 + 1 at its end); and psi in [0, 2 pi).
    """
    linear = table.linear
    i0, w, cycle, local = locate(tau_s, table.dt_s, table.period_s, table.loop, linear.shape[0])
    row = np.empty(linear.shape[1])
    for k in range(row.shape[0]):  # (element loops compile faster than array expressions)
        row[k] = (1.0 - w) * linear[i0, k] + w * linear[i0 + 1, k]
    n_feet = table.foot_yaw_rad.shape[1]
    delta = np.empty(3)
    for i in range(3):
        delta[i] = w * table.deltas[i0, i]
    rotation = mat3_mul(table.rot[i0], so3_exp_one(delta))
    if cycle != 0.0:
        c, s, dx, dy, yaw = cycle_transform(cycle, table.cycle_yaw_rad, table.cycle_offset_m)
        _turn(row, 0, c, s, dx, dy)
        _turn(row, 3, c, s, 0.0, 0.0)
        _turn(row, 6, c, s, 0.0, 0.0)
        for j in range(n_feet):
            _turn(row, 9 + 3 * j, c, s, dx, dy)
            row[9 + 3 * n_feet + j] += yaw
        for j in range(3):
            x, y = rotation[0, j], rotation[1, j]
            rotation[0, j] = c * x - s * y
            rotation[1, j] = s * x + c * y
    frame = i0 + 1 if w > 1 - 1e-9 else i0
    phase = 2 * math.pi * local / table.period_s % (2 * math.pi)
    return row, rotation, frame, phase


@njit(cache=True)
def sample_many(
    times_s: np.ndarray, table: PlaybackTable
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample_track` at (N,) times: rows (N, 9 + 4F), rotations (N, 3, 3), contact
    frames (N,), phases (N,) and cycle indices (N,)."""
    n = times_s.shape[0]
    rows = np.empty((n, table.linear.shape[1]))
    rotations = np.empty((n, 3, 3))
    frames = np.empty(n, dtype=np.int64)
    phases = np.empty(n)
    cycles = np.empty(n, dtype=np.int64)
    for k in range(n):
        row, rotation, frame, phase = sample_track(times_s[k], table)
        rows[k] = row
        rotations[k] = rotation
        frames[k], phases[k] = frame, phase
        cycles[k] = locate(
            times_s[k], table.dt_s, table.period_s, table.loop, table.linear.shape[0]
        )[2]
    return rows, rotations, frames, phases, cycles


@njit(cache=True)
def locate_many(
    times_s: np.ndarray, dt_s: float, period_s: float, loop: bool, n_frames: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`locate` at (N,) times: frame indices i0 (N,), weights w (N,) and cycle
    indices (N,), for any clip of ``n_frames`` frames (the full-body clip too)."""
    n = times_s.shape[0]
    frames = np.empty(n, dtype=np.int64)
    weights = np.empty(n)
    cycles = np.empty(n)
    for k in range(n):
        i0, w, cycle, _ = locate(times_s[k], dt_s, period_s, loop, n_frames)
        frames[k], weights[k], cycles[k] = i0, w, cycle
    return frames, weights, cycles
