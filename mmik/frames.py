"""Rigid frames of the SRB, its feet and the reference, and the alignment of poses to them.

SE(3) placements are ``pin.SE3`` (rotation, translation), body to world, metres;
twists are 6-vectors [linear (m), angular (rad)] in pinocchio's order.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from srb_env.character import Character
from srb_env.spatial import yaw_matrix, yaw_of


def srb_frame(com_pos_m: np.ndarray, rot: np.ndarray) -> pin.SE3:
    """The SRB (COM) frame: (3, 3) orientation ``rot`` at the (3,) COM position."""
    return pin.SE3(np.asarray(rot, dtype=float), np.asarray(com_pos_m, dtype=float))


def foot_frame(foot_pos_m: np.ndarray, foot_yaw_rad: float) -> pin.SE3:
    """F(F_j, f_j) of eq. 7 and 9: the foot's heading ``foot_yaw_rad`` at its position."""
    return pin.SE3(yaw_matrix(float(foot_yaw_rad)), np.asarray(foot_pos_m, dtype=float))


def heading_rotation(rot: np.ndarray) -> np.ndarray:
    """R^{y{g}} of eq. 8-9 (our z): (3, 3) rotation about world z by the heading of ``rot``."""
    return yaw_matrix(float(yaw_of(rot)))


def align_pose(q: np.ndarray, pose_frame: pin.SE3, target_frame: pin.SE3) -> np.ndarray:
    """``q`` moved rigidly so that its frame ``pose_frame`` lands on ``target_frame``.

    The free-flyer root placement is pre-multiplied by M = target * pose^-1 (so the COM
    frame, every body and contact point move by M); the joints are unchanged.

    Args:
        q: (nq,) configuration, free-flyer root first (x, y, z, qx, qy, qz, qw).
        pose_frame: a frame attached to the pose (e.g. its COM frame), world.
        target_frame: where that frame should be.

    Returns:
        A new (nq,) configuration.
    """
    move = target_frame * pose_frame.inverse()
    out = q.copy()
    out[:7] = pin.SE3ToXYZQUAT(move * pin.XYZQUATToSE3(q[:7]))
    return out


def contact_point_positions(character: Character, q: np.ndarray) -> np.ndarray:
    """(N, F, K, 3) world positions of the contact frames for poses ``q`` (N, nq)."""
    model = character.model
    data = model.createData()
    ids = character.contact_frame_ids()
    out = np.empty((len(q), *ids.shape, 3))
    for t, x in enumerate(q):
        pin.framesForwardKinematics(model, data, x)
        for (j, k), fid in np.ndenumerate(ids):
            out[t, j, k] = data.oMf[int(fid)].translation
    return out
