"""Centroidal velocity of a full-body pose: I_f^-1 J_m x_dot (supplement eq. 8-9).

J_m is the centroidal momentum matrix A_g (6 x nv: the generalized velocity to the
centroidal momentum h_g = [linear, angular] at the COM, world axes) and I_f the
composite rigid-body inertia I_g at the COM (6 x 6, block diagonal [m 1, I_c] there).
Both come from one call of pinocchio's ``ccrba``, which returns A_g (the matrix
``computeCentroidalMap`` computes) and fills ``data.Ig``; calling
``computeCentroidalMap`` as well would redo the same pass. I_f^-1 J_m x_dot is then the
COM velocity (m/s) over the body's average angular velocity (rad/s).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def centroidal_map(
    model: pin.Model, data: pin.Data, q: np.ndarray, zero_v: np.ndarray
) -> np.ndarray:
    """(6, nv) I_f^-1 J_m at configuration ``q`` (rows: COM velocity, average angular velocity).

    Also leaves ``data``'s forward kinematics at ``q``. ``zero_v`` is an (nv,) zero array
    (``ccrba`` takes a velocity; the map does not depend on it).
    """
    ag = pin.ccrba(model, data, q, zero_v)
    inertia = data.Ig
    out = np.empty_like(ag)
    out[:3] = ag[:3] / inertia.mass
    out[3:] = np.linalg.solve(inertia.inertia, ag[3:])
    return out


def centroidal_velocity(
    model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """(6,) I_f^-1 J_m v at ``q``: [COM velocity (m/s), average angular velocity (rad/s)], world."""
    pin.ccrba(model, data, q, v)
    h, inertia = data.hg, data.Ig
    return np.concatenate([h.linear / inertia.mass, np.linalg.solve(inertia.inertia, h.angular)])
