"""Closing the seam of a looping clip.

Mocap loops do not close exactly: the last frame of the shipped DeepMimic walk
differs from its first by up to 0.49 rad at a shoulder and 7 degrees of pelvis
heading, while the velocities on either side of the seam agree (the clip is a
cycle with a pose offset). Like DeepMimic, we take one cycle to move the
character by a horizontal translation only: the root's horizontal displacement
from the first to the last frame, with no change of heading. The full-body
frames are kept as recorded (contact detection and the COM stay exact
per frame); each reference SRB signal is made periodic by spreading its seam
residual linearly over the cycle, which leaves frame 0 untouched, makes the last
frame the first one advanced by a cycle, and adds the same small constant
rate (residual / cycle) throughout: the smoothest change that closes the loop.
"""

from __future__ import annotations

import numpy as np

from srb_env.motion.motion import Motion


def cycle_displacement_m(motion: Motion) -> np.ndarray:
    """(3,) horizontal root displacement from the first to the last frame (z = 0)."""
    shift = motion.q[-1, :3] - motion.q[0, :3]
    return np.array([shift[0], shift[1], 0.0])


def spread_seam_residual(signal: np.ndarray, last_target: np.ndarray) -> np.ndarray:
    """``signal`` (T, ...) plus the residual ``last_target - signal[-1]`` ramped from 0 to 1.

    Returns a new array whose frame 0 is unchanged and whose last frame is ``last_target``.
    """
    ramp = np.linspace(0.0, 1.0, len(signal)).reshape(-1, *([1] * (signal.ndim - 1)))
    return signal + ramp * (np.asarray(last_target) - signal[-1])
