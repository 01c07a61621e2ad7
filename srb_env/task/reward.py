"""The tracking reward: r = exp(-k_p e_pose) exp(-k_v e_vel) r_heading.

With the simulated SRB (p, R, v, w), the reference SRB at the current phase
(p_hat, R_hat, v_hat, w_hat), all world frame:

* ``e_pose = w_rot e_rot + w_com e_com + w_feet e_feet`` with
  ``e_rot = ||log(R_hat^T R)||^2`` (rad^2, the squared rotation angle between the two),
  ``e_com = ||p - p_hat||^2`` (m^2), and
  ``e_feet`` (m^2) the mean, over the toe and heel points of the feet the reference has
  in stance, of the squared horizontal error of the point relative to its COM,
  ``||(c - p)_xy - (c_hat - p_hat)_xy||^2`` (0 when the reference is in flight);
* ``e_vel = w_lin ||v - v_hat||^2 + w_ang ||w - w_hat||^2`` (m^2/s^2 and rad^2/s^2);
* ``r_heading = exp(w_f (cos(yaw - yaw_hat) - 1))``, yaw the heading about world z and
  yaw_hat the target heading: the command when the task has one (docs/steering.md),
  otherwise the reference's.

k_p = k_v = 2 as in the authors' code; the weights inside the errors are this project's (the
authors' code mixes the same kinds of terms with its own weights): a 0.1 m COM or foot
error, a 0.3 rad orientation error or a 0.5 m/s velocity error each cost about a factor
exp(-0.2) = 0.82. r lies in (0, 1], 1 for exact tracking.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from srb_env.compiled import inner_kernel
from srb_env.sim.reference_clock import ReferenceState
from srb_env.sim.rigid_body import StateRecord
from srb_env.spatial import heading_rad, mat3_mul, so3_log_one


class RewardWeights(NamedTuple):
    """Weights of the reward terms (see the module docstring); a record the compiled
    :func:`reward_terms` reads by name, validated by :meth:`checked`.

    Attributes:
        pose_scale: k_p (2, as the authors' code).
        velocity_scale: k_v (2).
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

    def checked(self) -> RewardWeights:
        """The same weights as floats, validated.

        Raises:
            ValueError: a negative or non-finite weight (named).
        """
        values = RewardWeights(*(float(v) for v in self))
        for name, value in values._asdict().items():
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"reward_weights.{name} must be finite and >= 0, got {value}")
        return values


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


@inner_kernel
def reward_terms(
    body: StateRecord,
    points_xy_m: np.ndarray,
    reference: ReferenceState,
    tracking_com_pos_m: np.ndarray,
    ref_points_xy_m: np.ndarray,
    target_heading_rad: float,
    weights: RewardWeights,
) -> RewardTerms:
    """The reward of the module docstring.

    Args:
        body: the simulated SRB.
        points_xy_m: (F, K, 2) simulated contact-point ground positions.
        reference: the reference now (orientation, velocities and contact flags are read).
        tracking_com_pos_m: (3,) p_hat, the COM the reward tracks (the simulation's
            tracking target: the reference COM, anchored as configured).
        ref_points_xy_m: (F, K, 2) reference contact-point ground positions.
        target_heading_rad: yaw_hat of the heading term: the commanded heading, or the
            reference's when there is no command (rad about world z).
        weights: term weights.
    """
    rot_error = so3_log_one(mat3_mul(reference.rot.T, body.rotation))
    com_error = np.empty(3)
    e_rot = e_com = lin_sq = ang_sq = 0.0
    for i in range(3):  # (element loops compile faster than array expressions)
        com_error[i] = body.position_m[i] - tracking_com_pos_m[i]
        e_rot += rot_error[i] * rot_error[i]
        e_com += com_error[i] * com_error[i]
        lin_error = body.linear_velocity_mps[i] - reference.com_vel_mps[i]
        ang_error = body.angular_velocity_radps[i] - reference.ang_vel_radps[i]
        lin_sq += lin_error * lin_error
        ang_sq += ang_error * ang_error
    # (c - p) - (c_hat - p_hat) = (c - c_hat) - (p - p_hat), horizontally, over the
    # points of the feet the reference has in stance.
    total, count = 0.0, 0
    for j in range(points_xy_m.shape[0]):
        if reference.contact[j]:
            for k in range(points_xy_m.shape[1]):
                dx = points_xy_m[j, k, 0] - ref_points_xy_m[j, k, 0] - com_error[0]
                dy = points_xy_m[j, k, 1] - ref_points_xy_m[j, k, 1] - com_error[1]
                total += dx * dx + dy * dy
                count += 1
    e_feet = total / count if count else 0.0
    e_pose = weights.rotation * e_rot + weights.com * e_com + weights.feet * e_feet
    e_vel = weights.linear_velocity * lin_sq + (weights.angular_velocity * ang_sq)
    dyaw = heading_rad(body.rotation) - target_heading_rad
    heading_term = math.exp(weights.heading * (math.cos(dyaw) - 1.0))
    reward = (
        math.exp(-weights.pose_scale * e_pose)
        * math.exp(-weights.velocity_scale * e_vel)
        * heading_term
    )
    return RewardTerms(reward, e_rot, e_com, e_feet, e_pose, e_vel, heading_term)
