"""The policy's action: validation, clipping and scaling (docs/environment.md).

The action is a ``Box(-1, 1, (10,))`` vector; after clipping to [-1, 1] it is multiplied by
the task's ``action_scale`` (``ACTION_SCALE = 0.2``, the authors', by default) and read
as, all in the simulated SRB's heading frame (x forward, y left, z up; rotation about
world z by the SRB's heading):

====== ================================================ ==========
index  meaning                                          unit
====== ================================================ ==========
0, 1   left foot landing offset a_s (dx, dy), eq. 1     m
2, 3   right foot landing offset a_s (dx, dy), eq. 1    m
4-6    offset of the desired COM linear velocity        m/s
7-9    offset of the desired SRB angular velocity       rad/s
====== ================================================ ==========

The authors squash with tanh before scaling; here the policy's Gaussian output is clipped
(SB3 clips to the Box itself for PPO), which keeps zero action exactly the reference.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

#: Size of the action vector.
ACTION_DIM = 10
#: The authors' code scales the action by 0.2.
ACTION_SCALE = 0.2
#: Names of the action entries, in order.
ACTION_NAMES = (
    "left_landing_dx",
    "left_landing_dy",
    "right_landing_dx",
    "right_landing_dy",
    "linear_velocity_offset_x",
    "linear_velocity_offset_y",
    "linear_velocity_offset_z",
    "angular_velocity_offset_x",
    "angular_velocity_offset_y",
    "angular_velocity_offset_z",
)


class ScaledAction(NamedTuple):
    """The action in physical units, heading frame (a named tuple: one per env step).

    Attributes:
        landing_xy_m: (2, 2) per foot [left, right] landing offset (dx, dy), m.
        linear_velocity_mps: (3,) desired COM velocity offset, m/s.
        angular_velocity_radps: (3,) desired angular velocity offset, rad/s.
    """

    landing_xy_m: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray


def scale_action(action: np.ndarray, scale: float = ACTION_SCALE) -> ScaledAction:
    """Validate, clip to [-1, 1] and scale a raw action.

    Args:
        action: (10,) raw action, any float dtype.
        scale: multiplier after clipping.

    Raises:
        ValueError: wrong shape, or a NaN or infinite entry (the message names them).
    """
    a = np.asarray(action, dtype=float)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    scaled, finite = clip_and_scale(a, float(scale))
    if not finite:
        entries = ", ".join(
            f"{ACTION_NAMES[i]}[{i}]={a[i]}" for i in np.flatnonzero(~np.isfinite(a))
        )
        raise ValueError(f"action has NaN or infinite entries: {entries}")
    return ScaledAction(scaled[:4].reshape(2, 2), scaled[4:7], scaled[7:10])


@njit(cache=True)
def clip_and_scale(action: np.ndarray, scale: float) -> tuple[np.ndarray, bool]:
    """(n,) the action clipped to [-1, 1] and multiplied by ``scale``; and whether every
    entry was finite (a NaN would pass the clip)."""
    out = np.empty(len(action))
    finite = True
    for i in range(len(action)):
        finite &= math.isfinite(action[i])
        out[i] = min(max(action[i], -1.0), 1.0) * scale
    return out, finite


@njit(cache=True)
def velocity_offset_world(
    yaw_rad: float, linear_mps: np.ndarray, angular_radps: np.ndarray
) -> np.ndarray:
    """(6,) the action's velocity offsets (heading frame) in world axes: R_z(yaw) applied
    to the linear (3,) and angular (3,) parts."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.empty(6)
    out[0], out[1] = c * linear_mps[0] - s * linear_mps[1], s * linear_mps[0] + c * linear_mps[1]
    out[3] = c * angular_radps[0] - s * angular_radps[1]
    out[4] = s * angular_radps[0] + c * angular_radps[1]
    out[2], out[5] = linear_mps[2], angular_radps[2]
    return out
