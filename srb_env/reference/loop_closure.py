"""Closing the seam of a looping clip: the cycle's rigid motion, and the residual.

Mocap loops do not close exactly: the last frame of the shipped DeepMimic walk
differs from its first by up to 0.49 rad at a shoulder and 7 degrees of pelvis
heading, while the velocities on either side of the seam agree (the clip is a
cycle with a pose offset). One cycle moves the character by a rigid motion about
the vertical, x -> Rz(theta) x + d: a turn theta (zero for a straight clip; see
``srb_reference`` for how it is measured and when it is kept) and the horizontal
translation d that takes the root's first frame to its last one. The full-body
frames are kept as recorded (contact detection and the COM stay exact per
frame); each reference SRB signal is made periodic under that motion by
spreading its seam residual linearly over the cycle, which leaves frame 0
untouched, makes the last frame the first one moved by a cycle, and adds the same
small constant rate (residual / cycle) throughout: the smoothest change that
closes the loop. Cycle k is moved by the k-th power of the motion
(``playback.cycle_transform``), so a turning clip plays along its arc.
"""

from __future__ import annotations

import numpy as np

from srb_env.motion.motion import Motion
from srb_env.spatial import yaw_matrix


def cycle_translation_m(motion: Motion, yaw_rad: float) -> np.ndarray:
    """(3,) the translation d of one cycle turning by ``yaw_rad``: the root's last
    horizontal position minus its first one turned (z = 0)."""
    first = yaw_matrix(yaw_rad) @ np.asarray(motion.q[0, :3], dtype=float)
    shift = motion.q[-1, :3] - first
    return np.array([shift[0], shift[1], 0.0])


def move_points(points_m: np.ndarray, yaw_rad: float, translation_m: np.ndarray) -> np.ndarray:
    """(..., 3) points moved by x -> Rz(yaw) x + translation."""
    return np.asarray(points_m) @ yaw_matrix(yaw_rad).T + translation_m


def spread_seam_residual(signal: np.ndarray, last_target: np.ndarray) -> np.ndarray:
    """``signal`` (T, ...) plus the residual ``last_target - signal[-1]`` ramped from 0 to 1.

    Returns a new array whose frame 0 is unchanged and whose last frame is ``last_target``.
    """
    ramp = np.linspace(0.0, 1.0, len(signal)).reshape(-1, *([1] * (signal.ndim - 1)))
    return signal + ramp * (np.asarray(last_target) - signal[-1])
