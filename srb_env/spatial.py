"""Rotation and frame helpers shared by the character, motion and simulation code.

The project's world frame is z-up, right-handed, in metres: x forward (the clip's
initial facing direction as recorded), y to the character's left, z up. Mocap
sources are y-up; they are converted once, at load, by the proper rotation
``Y_UP_TO_Z_UP`` (+90 degrees about x), which maps (x, y, z) to (x, -z, y).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from srb_env.compiled import inner_kernel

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


# --- Compiled kernels for one rotation and 3x3 products ---------------------------------
# The vectorised helpers above cost tens of microseconds on a single (3,) vector because of
# their broadcasting machinery; the simulation needs these several times per 120 Hz step,
# inside its compiled kernels (numba), where each is a few nanoseconds. Callable from
# Python too (on float64 arrays). ``cache=True`` keeps the machine code on disk
# (``__pycache__``), so only the first import after a change pays the compilation.


@inner_kernel
def wrap_angle_one(angle_rad: float) -> float:
    """One angle wrapped to [-pi, pi) (the scalar form of :func:`wrap_angle`)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def heading_rad(rot: np.ndarray) -> float:
    """Heading (rad about world z) of the body x axis of one (3, 3) rotation: the yaw of
    the heading frame (docs/conventions.md); the scalar form of :func:`yaw_of`."""
    return math.atan2(rot[1, 0], rot[0, 0])


@inner_kernel
def so3_exp_one(omega: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for one rotation vector: (3,) rad -> (3, 3) rotation matrix."""
    x, y, z = omega[0], omega[1], omega[2]
    theta_sq = x * x + y * y + z * z
    if theta_sq < 1e-16:
        # Second-order Taylor series; the exact terms lose all precision below this.
        a, b = 1.0 - theta_sq / 6.0, 0.5 - theta_sq / 24.0
    else:
        theta = math.sqrt(theta_sq)
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta_sq
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = 1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y
    out[1, 0], out[1, 1], out[1, 2] = b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x
    out[2, 0], out[2, 1], out[2, 2] = b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)
    return out


@inner_kernel
def so3_log_one(rot: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad, angle in [0, pi], of one (3, 3) rotation matrix.

    Goes through the unit quaternion (largest-component branch), so it stays accurate
    near angle pi, where the trace formula is ill-conditioned.
    """
    m00, m11, m22 = rot[0, 0], rot[1, 1], rot[2, 2]
    trace = m00 + m11 + m22
    if trace > max(m00, m11, m22):
        s = 2.0 * math.sqrt(max(1.0 + trace, 1e-300))
        w, x = 0.25 * s, (rot[2, 1] - rot[1, 2]) / s
        y, z = (rot[0, 2] - rot[2, 0]) / s, (rot[1, 0] - rot[0, 1]) / s
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 1e-300))
        w, x = (rot[2, 1] - rot[1, 2]) / s, 0.25 * s
        y, z = (rot[0, 1] + rot[1, 0]) / s, (rot[0, 2] + rot[2, 0]) / s
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 - m00 + m11 - m22, 1e-300))
        w, x = (rot[0, 2] - rot[2, 0]) / s, (rot[0, 1] + rot[1, 0]) / s
        y, z = 0.25 * s, (rot[1, 2] + rot[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(max(1.0 - m00 - m11 + m22, 1e-300))
        w, x = (rot[1, 0] - rot[0, 1]) / s, (rot[0, 2] + rot[2, 0]) / s
        y, z = (rot[1, 2] + rot[2, 1]) / s, 0.25 * s
    if w < 0.0:  # q and -q are the same rotation; w >= 0 keeps the angle in [0, pi]
        w, x, y, z = -w, -x, -y, -z
    sin_half = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 if sin_half < 1e-12 else 2.0 * math.atan2(sin_half, w) / sin_half
    out = np.empty(3)
    out[0], out[1], out[2] = scale * x, scale * y, scale * z
    return out


@inner_kernel
def cross_one(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product a x b of two (3,) vectors (np.cross's overhead dominates on one pair)."""
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


#: The types :func:`mat3_vec`, :func:`mat3_mul` compile for, once: any float64 array
#: (C, F or strided, read-only or not) converts to them.
_ANY_MATRIX = types.Array(types.float64, 2, "A", readonly=True)
_ANY_VECTOR = types.Array(types.float64, 1, "A", readonly=True)
_MATRIX = types.Array(types.float64, 2, "C")
_VECTOR = types.Array(types.float64, 1, "C")


@inner_kernel(signature=_VECTOR(_ANY_MATRIX, _ANY_VECTOR))
def mat3_vec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3,) M v for a (3, 3) matrix and a (3,) vector."""
    out = np.empty(3)
    for i in range(3):
        out[i] = m[i, 0] * v[0] + m[i, 1] * v[1] + m[i, 2] * v[2]
    return out


@inner_kernel
def mat3_tvec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(3,) M^T v for a (3, 3) matrix and a (3,) vector."""
    out = np.empty(3)
    for i in range(3):
        out[i] = m[0, i] * v[0] + m[1, i] * v[1] + m[2, i] * v[2]
    return out


@inner_kernel(signature=_MATRIX(_ANY_MATRIX, _ANY_MATRIX))
def mat3_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) A B for (3, 3) matrices."""
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            out[i, j] = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
    return out
