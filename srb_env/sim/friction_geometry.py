"""Friction pyramids at the contact points and the linear maps of their edge weights.

Each contact point c_i with unit terrain normal n_i gets a 4-edge pyramid inscribed in the
Coulomb cone ``|f_t| <= mu f_n`` (docs/simulation.md, "Contact QP"); a contact force is a
non-negative combination ``sum_k lambda_ik e_ik`` of its edges. :func:`stance_maps` stacks
every linear map of the active points' weights that the contact QP needs (its wrench
``G = J^T V`` about the world origin, the point forces, and the linear acceleration), so
that one product gives all of them; they depend on the stance geometry only.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from srb_env.compiled import inner_kernel
from srb_env.spatial import cross_one

#: Edges per friction pyramid.
EDGES_PER_POINT = 4


@inner_kernel
def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t1, t2), each (N, 3), with (t1, t2, n) right-handed orthonormal.

    t1 is world x projected onto the tangent plane (world y where n is close to x), so on
    flat ground the pyramid edges point along +-x and +-y.

    Args:
        normals: (N, 3) unit normals.
    """
    t1 = np.empty_like(normals)
    t2 = np.empty_like(normals)
    for i in range(normals.shape[0]):  # (element loops compile faster than array expressions)
        n = normals[i]
        axis = 1 if abs(n[0]) > 0.9 else 0  # the world axis projected: ref = e_axis
        along = n[axis]  # ref . n
        norm_sq = 0.0
        for k in range(3):
            t1[i, k] = (1.0 if k == axis else 0.0) - along * n[k]
            norm_sq += t1[i, k] * t1[i, k]
        norm = math.sqrt(norm_sq)
        for k in range(3):
            t1[i, k] /= norm
        cross = cross_one(n, t1[i])
        for k in range(3):
            t2[i, k] = cross[k]
    return t1, t2


@inner_kernel
def friction_pyramid(normals: np.ndarray, mu: float) -> np.ndarray:
    """Unit edge directions of the 4-edge friction pyramid at each point, (N, 4, 3).

    Edges are ``(n +- mu t1, n +- mu t2) / sqrt(1 + mu^2)``: each lies on the Coulomb
    cone ``|f_t| <= mu f_n``, so their non-negative combinations (the inscribed pyramid)
    are inside it.

    Args:
        normals: (N, 3) unit contact normals (pointing out of the ground).
        mu: friction coefficient.
    """
    t1, t2 = tangent_basis(normals)
    norm = math.sqrt(1.0 + mu * mu)
    edges = np.empty((normals.shape[0], EDGES_PER_POINT, 3))
    for i in range(normals.shape[0]):  # (element loops compile faster than array expressions)
        for k in range(3):
            edges[i, 0, k] = (normals[i, k] + mu * t1[i, k]) / norm
            edges[i, 1, k] = (normals[i, k] - mu * t1[i, k]) / norm
            edges[i, 2, k] = (normals[i, k] + mu * t2[i, k]) / norm
            edges[i, 3, k] = (normals[i, k] - mu * t2[i, k]) / norm
    return edges


@njit(cache=True)
def stance_maps(
    points_m: np.ndarray, normals: np.ndarray, active: np.ndarray, mu: float, mass_kg: float
) -> np.ndarray:
    """The stacked maps of the active points' edge weights, (12 + 3N, 4 A).

    Column ``4 a + k`` belongs to edge k of the a-th active point. Rows 0-2: ``E / m``
    (linear acceleration per unit weight); rows 3-5: zero (the angular acceleration,
    filled per step by :func:`srb_env.sim.contact_qp_kernels.qp_data`); rows 6-8: E
    (force); rows 9-11: ``c_i x e_ik`` (moment about the world origin); rows 12 + 3i..:
    the force of point i (zero rows for inactive points).

    Args:
        points_m: (N, 3) contact points, world frame (m).
        normals: (N, 3) terrain normals at them (normalised here).
        active: (N,) bool, the A active points.
        mu: friction coefficient.
        mass_kg: body mass m.
    """
    index = np.flatnonzero(active)
    unit = np.empty((len(index), 3))
    for col in range(len(index)):  # (element loops compile faster than array expressions)
        n = normals[index[col]]
        norm_sq = 0.0
        for k in range(3):
            norm_sq += n[k] * n[k]
        norm = math.sqrt(norm_sq)
        for k in range(3):
            unit[col, k] = n[k] / norm
    edges = friction_pyramid(unit, mu)
    maps = np.zeros((12 + 3 * len(active), EDGES_PER_POINT * len(index)))
    for col in range(len(index)):
        point = index[col]
        for k in range(EDGES_PER_POINT):
            j = EDGES_PER_POINT * col + k
            edge = edges[col, k]
            moment = cross_one(points_m[point], edge)
            for i in range(3):
                maps[i, j] = edge[i] / mass_kg
                maps[6 + i, j] = edge[i]
                maps[9 + i, j] = moment[i]
                maps[12 + 3 * point + i, j] = edge[i]
    return maps
