"""Rigid edits of a clip's root: turning it progressively about the vertical, trimming it.

:func:`turn_progressively` bends a clip's path: frame i's root orientation is turned
about world z by ``alpha_i = yaw_rate * t_i`` and each root step (x, y) between frames
by the angle at its midpoint, so a straight walk becomes a walk along a circular arc
that turns ``yaw_rate * T`` per cycle (a documented synthetic turning clip, the
inverse of straightening a turning one). Joint angles and root heights are kept, so
the pose is the clip's; the stance foot, turned about the root rather than about
itself, slides by about yaw rate x its distance from the root (0.1 m/s for 50 deg a
cycle on the walk).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from srb_env.motion.motion import Motion
from srb_env.spatial import matrix_to_quat_xyzw, quat_wxyz_to_matrix, yaw_matrix


def _root_rotations(q: np.ndarray) -> np.ndarray:
    """(T, 3, 3) root rotations of pinocchio free-flyer configurations (quaternion xyzw)."""
    xyzw = q[:, 3:7]
    return quat_wxyz_to_matrix(np.concatenate([xyzw[:, 3:4], xyzw[:, :3]], axis=1))


def turn_progressively(
    motion: Motion, yaw_rate_radps: float | np.ndarray, name: str | None = None
) -> Motion:
    """``motion`` with its root turned about world z at ``yaw_rate_radps`` (module docstring).

    Args:
        motion: the clip.
        yaw_rate_radps: turn rate (rad/s, positive to the left), a scalar or (T,) per frame.
        name: the new clip's name (default: the old one plus ``-turned``).

    Returns:
        A new ``Motion`` (same character, frame time and loop flag); frame 0 is unchanged.
    """
    q = np.array(motion.q, dtype=float)
    rate = np.broadcast_to(np.asarray(yaw_rate_radps, dtype=float), (len(q),))
    # alpha_i = integral of the rate up to frame i (trapezoid): exact for a constant rate.
    alpha = np.r_[0.0, np.cumsum(0.5 * (rate[1:] + rate[:-1]) * motion.dt_s)]
    steps = np.diff(q[:, :3], axis=0)
    steps = np.einsum("tij,tj->ti", yaw_matrix(0.5 * (alpha[1:] + alpha[:-1])), steps)
    q[1:, 0:2] = q[0, 0:2] + np.cumsum(steps[:, 0:2], axis=0)
    q[:, 3:7] = matrix_to_quat_xyzw(yaw_matrix(alpha) @ _root_rotations(q))
    return dataclasses.replace(motion, q=q, name=name or f"{motion.name}-turned")


def trim_frames(motion: Motion, start: int, end: int) -> Motion:
    """``motion`` without its first ``start`` and last ``end`` frames (an open clip).

    Raises:
        ValueError: fewer than 2 frames would be left, or a negative count.
    """
    if start < 0 or end < 0:
        raise ValueError(f"{motion.source}: trim counts must be >= 0, got start {start}, end {end}")
    stop = motion.num_frames - end
    if stop - start < 2:
        raise ValueError(
            f"{motion.source}: trimming {start} leading and {end} trailing frames leaves "
            f"{max(stop - start, 0)} of {motion.num_frames}; a clip needs 2"
        )
    if start == 0 and end == 0:
        return motion
    return dataclasses.replace(motion, q=np.array(motion.q[start:stop]), loop=False)


def cut_loop(motion: Motion, first: int, last: int, name: str) -> Motion:
    """Frames ``first..last`` (inclusive) of an open clip as a loop: frame ``last`` is taken
    to repeat frame ``first`` one cycle on (the loop closure absorbs the residual)."""
    return dataclasses.replace(motion, q=np.array(motion.q[first : last + 1]), loop=True, name=name)
