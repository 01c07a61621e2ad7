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

import math
from dataclasses import dataclass

import numpy as np

from srb_env.spatial import so3_log_one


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


@dataclass(frozen=True)
class RewardTerms:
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
        return dict(self.__dict__)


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
    rot_error = so3_log_one(ref_rotation.T @ rotation)
    com_error = com_pos_m - ref_com_pos_m
    e_rot = float(rot_error @ rot_error)
    e_com = float(com_error @ com_error)
    if ref_stance.any():
        # (c - p) - (c_hat - p_hat) = (c - c_hat) - (p - p_hat), horizontally.
        point_error = (points_xy_m[ref_stance] - ref_points_xy_m[ref_stance]).reshape(-1, 2)
        point_error -= com_error[:2]
        e_feet = float(np.einsum("ij,ij->", point_error, point_error)) / len(point_error)
    else:
        e_feet = 0.0
    e_pose = weights.rotation * e_rot + weights.com * e_com + weights.feet * e_feet
    lin_error = linear_velocity_mps - ref_linear_velocity_mps
    ang_error = angular_velocity_radps - ref_angular_velocity_radps
    e_vel = weights.linear_velocity * float(lin_error @ lin_error) + (
        weights.angular_velocity * float(ang_error @ ang_error)
    )
    dyaw = math.atan2(rotation[1, 0], rotation[0, 0]) - math.atan2(
        ref_rotation[1, 0], ref_rotation[0, 0]
    )
    heading_term = math.exp(weights.heading * (math.cos(dyaw) - 1.0))
    reward = (
        math.exp(-weights.pose_scale * e_pose)
        * math.exp(-weights.velocity_scale * e_vel)
        * heading_term
    )
    return RewardTerms(reward, e_rot, e_com, e_feet, e_pose, e_vel, heading_term)
