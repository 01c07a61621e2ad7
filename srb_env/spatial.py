"""Rotation and frame helpers shared by the character, motion and simulation code.

The project's world frame is z-up, right-handed, in metres: x forward (the clip's
initial facing direction as recorded), y to the character's left, z up. Mocap
sources are y-up; they are converted once, at load, by the proper rotation
``Y_UP_TO_Z_UP`` (+90 degrees about x), which maps (x, y, z) to (x, -z, y).
"""

from __future__ import annotations

import numpy as np

#: Rotation taking y-up coordinates to the project's z-up world (Rx(+90 deg)).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def quat_wxyz_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions.

    Args:
        quat_wxyz: (..., 4) quaternions, scalar first. Must be unit norm.

    Returns:
        (..., 3, 3) rotation matrices.
    """
    w, x, y, z = np.moveaxis(np.asarray(quat_wxyz, dtype=float), -1, 0)
    out = np.empty((*w.shape, 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat_xyzw(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (scalar last, pinocchio's order) of rotation matrices.

    Args:
        rot: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4) quaternions (x, y, z, w) with w >= 0.
    """
    rot = np.asarray(rot, dtype=float)
    m00, m11, m22 = rot[..., 0, 0], rot[..., 1, 1], rot[..., 2, 2]
    # Squared magnitudes of each component; take the largest to stay well conditioned.
    sq = np.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22],
        axis=-1,
    )
    best = np.argmax(sq, axis=-1)
    quat = np.empty((*rot.shape[:-2], 4))
    s = 0.5 / np.sqrt(np.maximum(np.take_along_axis(sq, best[..., None], -1)[..., 0], 1e-300))
    d21, d02, d10 = (
        rot[..., 2, 1] - rot[..., 1, 2],
        rot[..., 0, 2] - rot[..., 2, 0],
        rot[..., 1, 0] - rot[..., 0, 1],
    )
    a01, a02, a12 = (
        rot[..., 0, 1] + rot[..., 1, 0],
        rot[..., 0, 2] + rot[..., 2, 0],
        rot[..., 1, 2] + rot[..., 2, 1],
    )
    cases = [
        (0.25 / s, a01 * s, a02 * s, d21 * s),
        (a01 * s, 0.25 / s, a12 * s, d02 * s),
        (a02 * s, a12 * s, 0.25 / s, d10 * s),
        (d21 * s, d02 * s, d10 * s, 0.25 / s),
    ]
    for k, comps in enumerate(cases):
        mask = best == k
        for i in range(4):
            quat[..., i] = np.where(mask, comps[i], quat[..., i] if k else 0.0)
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    return quat * np.where(quat[..., 3:4] < 0, -1.0, 1.0)


def yaw_of(rot: np.ndarray) -> np.ndarray:
    """Heading angle (rad) about world z of the body x axis of (..., 3, 3) rotations."""
    rot = np.asarray(rot)
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def yaw_matrix(yaw_rad: np.ndarray | float) -> np.ndarray:
    """(..., 3, 3) rotations about world z by ``yaw_rad``."""
    yaw = np.asarray(yaw_rad, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((*yaw.shape, 3, 3))
    out[..., 0, 0], out[..., 0, 1] = c, -s
    out[..., 1, 0], out[..., 1, 1] = s, c
    out[..., 2, 2] = 1.0
    return out


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def skew(vec: np.ndarray) -> np.ndarray:
    """(3, 3) cross-product matrix of a 3-vector."""
    x, y, z = vec
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation matrices exp([omega]) of (..., 3) rotation vectors."""
    omega = np.asarray(omega, dtype=float)
    theta = np.linalg.norm(omega, axis=-1)[..., None, None]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    k = np.zeros((*omega.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2] = -omega[..., 2], omega[..., 1]
    k[..., 1, 0], k[..., 1, 2] = omega[..., 2], -omega[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -omega[..., 1], omega[..., 0]
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of (..., 3, 3) rotation matrices (angle in [0, pi])."""
    quat = matrix_to_quat_xyzw(rot)  # w >= 0, so the angle lies in [0, pi]
    vec, w = quat[..., :3], quat[..., 3]
    sin_half = np.linalg.norm(vec, axis=-1)
    angle = 2 * np.arctan2(sin_half, w)
    scale = np.where(sin_half < 1e-12, 2.0, angle / np.maximum(sin_half, 1e-300))
    return vec * scale[..., None]
