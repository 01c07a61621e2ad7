"""The tracking reward (DESIGN, "reward"): r = exp(-k_p e_pose) exp(-k_v e_vel) r_heading.

With the simulated SRB (p, R, v, w), the reference SRB at the current phase
(p_hat, R_hat, v_hat, w_hat), all world frame:

* ``e_pose = w_rot e_rot + w_com e_com + w_feet e_feet`` with
  ``e_rot = ||log(R_hat^T R)||^2`` (rad^2, the squared rotation angle between the two),
  ``e_com = ||p - p_hat||^2`` (m^2), and
  ``e_feet`` (m^2) the mean, over the toe and heel points of the feet the reference has
  in stance, of the squared horizontal error of the point relative to its COM,
  ``||(c - p)_xy - (c_hat - p_hat)_xy||^2`` (0 when the reference is in flight);
* ``e_vel = w_lin ||v - v_hat||^2 + w_ang ||w - w_hat||^2`` (m^2/s^2 and rad^2/s^2);
* ``r_heading = exp(w_f (cos(yaw - yaw_hat) - 1))``, yaw the headings about world z.

k_p = k_v = 2 as in DESIGN; the weights inside the errors are this project's (the
authors' code mixes the same kinds of terms with its own weights): a 0.1 m COM or foot
error, a 0.3 rad orientation error or a 0.5 m/s velocity error each cost about a factor
exp(-0.2) = 0.82. r lies in (0, 1], 1 for exact tracking.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.spatial import mat3_mul, so3_log_one


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring).

    Attributes:
        pose_scale: k_p (DESIGN: 2).
        velocity_scale: k_v (DESIGN: 2).
        rotation: w_rot (1/rad^2).
        com: w_com (1/m^2).
        feet: w_feet (1/m^2).
        linear_velocity: w_lin (s^2/m^2).
        angular_velocity: w_ang (s^2/rad^2).
        heading: w_f (dimensionless).
    """

    pose_scale: float = 2.0
    velocity_scale: float = 2.0
    rotation: float = 1.0
    com: float = 10.0
    feet: float = 10.0
    linear_velocity: float = 0.4
    angular_velocity: float = 0.1
    heading: float = 2.0

    @functools.cached_property
    def array(self) -> np.ndarray:
        """(8,) the weights in field order, as :func:`reward_terms` takes them (computed once)."""
        return np.array([getattr(self, f.name) for f in dataclasses.fields(self)])


class RewardTerms(NamedTuple):
    """The reward and its parts (the env puts them in ``info["reward_terms"]``)."""

    reward: float
    e_rot: float
    e_com: float
    e_feet: float
    e_pose: float
    e_vel: float
    heading_term: float

    def as_dict(self) -> dict[str, float]:
        """The fields as a plain dict."""
        return self._asdict()


def tracking_reward(
    com_pos_m: np.ndarray,
    rotation: np.ndarray,
    linear_velocity_mps: np.ndarray,
    angular_velocity_radps: np.ndarray,
    points_xy_m: np.ndarray,
    ref_com_pos_m: np.ndarray,
    ref_rotation: np.ndarray,
    ref_linear_velocity_mps: np.ndarray,
    ref_angular_velocity_radps: np.ndarray,
    ref_points_xy_m: np.ndarray,
    ref_stance: np.ndarray,
    weights: RewardWeights,
) -> RewardTerms:
    """The reward of the module docstring.

    Args:
        com_pos_m, rotation, linear_velocity_mps, angular_velocity_radps: simulated SRB
            state, world frame ((3,), (3, 3), (3,), (3,)).
        points_xy_m: (F, K, 2) simulated contact-point ground positions.
        ref_com_pos_m, ref_rotation, ref_linear_velocity_mps, ref_angular_velocity_radps:
            the reference SRB at the current phase.
        ref_points_xy_m: (F, K, 2) reference contact-point ground positions.
        ref_stance: (F,) bool, the reference's contact flags.
        weights: term weights.
    """
    terms = reward_terms(
        np.asarray(com_pos_m, dtype=float),
        np.asarray(rotation, dtype=float),
        np.asarray(linear_velocity_mps, dtype=float),
        np.asarray(angular_velocity_radps, dtype=float),
        np.asarray(points_xy_m, dtype=float),
        np.asarray(ref_com_pos_m, dtype=float),
        np.asarray(ref_rotation, dtype=float),
        np.asarray(ref_linear_velocity_mps, dtype=float),
        np.asarray(ref_angular_velocity_radps, dtype=float),
        np.asarray(ref_points_xy_m, dtype=float),
        np.asarray(ref_stance, dtype=bool),
        weights.array,
    )
    return RewardTerms(*terms)


@njit(cache=True)
def reward_terms(
    com_pos_m: np.ndarray,
    rotation: np.ndarray,
    linear_velocity_mps: np.ndarray,
    angular_velocity_radps: np.ndarray,
    points_xy_m: np.ndarray,
    ref_com_pos_m: np.ndarray,
    ref_rotation: np.ndarray,
    ref_linear_velocity_mps: np.ndarray,
    ref_angular_velocity_radps: np.ndarray,
    ref_points_xy_m: np.ndarray,
    ref_stance: np.ndarray,
    weights: np.ndarray,
) -> tuple[float, float, float, float, float, float, float]:
    """The compiled reward of :func:`tracking_reward`: the fields of :class:`RewardTerms`.

    ``weights`` is ``RewardWeights.array``: pose_scale, velocity_scale, rotation,
    com, feet, linear_velocity, angular_velocity, heading.
    """
    w_pose, w_vel, w_rot, w_com, w_feet, w_lin, w_ang, w_heading = weights
    rot_error = so3_log_one(mat3_mul(ref_rotation.T, rotation))
    com_error = com_pos_m - ref_com_pos_m
    e_rot = np.sum(rot_error * rot_error)
    e_com = np.sum(com_error * com_error)
    # (c - p) - (c_hat - p_hat) = (c - c_hat) - (p - p_hat), horizontally, over the
    # points of the feet the reference has in stance.
    total, count = 0.0, 0
    for j in range(points_xy_m.shape[0]):
        if ref_stance[j]:
            for k in range(points_xy_m.shape[1]):
                dx = points_xy_m[j, k, 0] - ref_points_xy_m[j, k, 0] - com_error[0]
                dy = points_xy_m[j, k, 1] - ref_points_xy_m[j, k, 1] - com_error[1]
                total += dx * dx + dy * dy
                count += 1
    e_feet = total / count if count else 0.0
    e_pose = w_rot * e_rot + w_com * e_com + w_feet * e_feet
    lin_error = linear_velocity_mps - ref_linear_velocity_mps
    ang_error = angular_velocity_radps - ref_angular_velocity_radps
    e_vel = w_lin * np.sum(lin_error * lin_error) + w_ang * np.sum(ang_error * ang_error)
    dyaw = math.atan2(rotation[1, 0], rotation[0, 0]) - math.atan2(
        ref_rotation[1, 0], ref_rotation[0, 0]
    )
    heading_term = math.exp(w_heading * (math.cos(dyaw) - 1.0))
    reward = math.exp(-w_pose * e_pose) * math.exp(-w_vel * e_vel) * heading_term
    return reward, e_rot, e_com, e_feet, e_pose, e_vel, heading_term
