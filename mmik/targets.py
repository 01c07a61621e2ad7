"""What MMIK's eq. 9 asks of each output frame, from the SRB rollout and the deltas.

Per frame t (phase psi_t, reference time tau_t):

* x_bar_t: the full-body reference at tau_t (cycle shift included, loop seam blended;
  ``FullBodyReference``) moved rigidly so that its COM frame T_check(tau_t) lands on
  the SRB frame times the COM-frame delta, T_t exp(Delta T(psi_t)) (eq. 6, 9); and
  x_bar_dot_t = difference(x_bar_{t-1}, x_bar_t) / dt (zero at t = 0).
* Contact targets (first term of eq. 9): F(F_t^j, f_t^j) Delta c^jk(psi_t), the
  delta's points carried by the SRB foot frame. For a stance foot, the points that
  the delta keeps on the ground are put on the SRB's own contact points instead (so
  the full body stands where the SRB's contact forces act) and the points it lifts
  (the heel rising before toe-off) follow the delta; between ``lift_band_m`` heights
  the two are blended linearly, so the target moves continuously.
* Centroidal velocity target (third term): v_t + Ad_{R_y} Delta v(psi_t).
* The push (fourth term): the rollout's force and point of application.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmik.deltas import Deltas
from mmik.frames import align_pose, srb_frame
from mmik.fullbody_reference import FullBodyReference
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.rollout_file import Rollout
from srb_env.spatial import yaw_matrix, yaw_of

#: Heights (m) of a delta contact point above its foot frame between which a stance
#: foot's target goes from the SRB's contact point to the delta's.
DEFAULT_LIFT_BAND_M = (0.02, 0.05)


@dataclass(frozen=True, eq=False)
class Targets:
    """Per-frame targets of eq. 9 for N output frames (module docstring).

    Attributes:
        pose: (N, nq) x_bar.
        pose_vel: (N, nv) x_bar_dot by backward difference (row 0 zero).
        contact_points_m: (N, F, K, 3) contact-point targets, world.
        centroidal_vel: (N, 6) [m/s, rad/s] world-frame centroidal velocity targets.
        push_force_n: (N, 3) external force (zero when none).
        push_point_m: (N, 3) its point of application.
    """

    pose: np.ndarray
    pose_vel: np.ndarray
    contact_points_m: np.ndarray
    centroidal_vel: np.ndarray
    push_force_n: np.ndarray
    push_point_m: np.ndarray


def contact_targets(
    roll: Rollout, delta_points_m: np.ndarray, lift_band_m: tuple[float, float]
) -> np.ndarray:
    """(N, F, K, 3) contact targets of eq. 9's first term (module docstring).

    Args:
        roll: the rollout at the output rate.
        delta_points_m: (N, F, K, 3) Delta c at each frame's phase, foot frames.
        lift_band_m: (low, high) blend heights, m.
    """
    rot = yaw_matrix(roll.foot_yaw_rad)  # (N, F, 3, 3)
    delta_world = roll.foot_pos_m[:, :, None] + np.einsum("nfij,nfkj->nfki", rot, delta_points_m)
    low, high = lift_band_m
    lifted = np.clip((delta_points_m[..., 2] - low) / (high - low), 0.0, 1.0)
    share = np.where(roll.contact[:, :, None], lifted, 1.0)[..., None]
    return share * delta_world + (1.0 - share) * roll.contact_points_m


def rollout_targets(
    roll: Rollout,
    model: pin.Model,
    reference: FullBodyReference,
    ref: ReferenceSRB,
    deltas: Deltas,
    lift_band_m: tuple[float, float] = DEFAULT_LIFT_BAND_M,
) -> Targets:
    """Targets for every step of ``roll`` (already at the output frame time ``deltas.dt_s``)."""
    n, dt = roll.num_steps, deltas.dt_s
    tau = roll.reference_time_s
    delta = deltas.at(roll.phase_rad)
    ref_now = sample_reference(ref, tau)
    q_ref = reference.poses(tau)
    pose = np.empty_like(q_ref)
    for t in range(n):
        target = srb_frame(roll.com_pos_m[t], roll.rot[t]) * pin.exp6(delta.com_frame[t])
        pose[t] = align_pose(q_ref[t], srb_frame(ref_now.com_pos_m[t], ref_now.rot[t]), target)
    pose_vel = np.zeros((n, model.nv))
    for t in range(1, n):
        pose_vel[t] = pin.difference(model, pose[t - 1], pose[t]) / dt
    heading = yaw_matrix(yaw_of(roll.rot))  # (N, 3, 3)
    dv = delta.centroidal_vel.reshape(n, 2, 3)
    velocity = np.concatenate([roll.lin_vel_mps, roll.ang_vel_radps], axis=1)
    velocity += np.einsum("nij,nsj->nsi", heading, dv).reshape(n, 6)  # Ad_{R_y}
    return Targets(
        pose=pose,
        pose_vel=pose_vel,
        contact_points_m=contact_targets(roll, delta.contact_points_m, lift_band_m),
        centroidal_vel=velocity,
        push_force_n=roll.push_force_n,
        push_point_m=roll.push_point_m,
    )
