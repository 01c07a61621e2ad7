"""Compiled per-step maths of the contact QP: its data before OSQP, its outputs after.

The QP (:mod:`srb_env.sim.contact_qp`) is solved in the Jacobi-scaled variables
``z_j = lambda_j / d_j`` with ``d_j = (|A_j|^2 + reg)^-1/2`` and the cost multiplied by
``cost_scale``:

    P = k D (A^T A + reg I) D  (diagonal exactly k),   q = k D A^T (c - qdd_des)

with ``A = M^-1 G`` (acceleration per unit edge weight), c the free acceleration and
``k = cost_scale``; A's yaw row and that of ``c - qdd_des`` are multiplied by
``sqrt(w_yaw)`` (``CostScaling.yaw_scale``, 1 in the supplement's cost). One compiled
call per QP step, :func:`prepare_qp`, computes c and, if the stance geometry is the one
the stance data were built for, writes P and q into the OSQP solver's buffers;
:func:`contact_outputs` turns OSQP's solution into the acceleration, the contact wrench
and the point forces.

:func:`prepare_qp` reads records (NamedTuples): the body
(:class:`~srb_env.sim.rigid_body.BodyRecord`), its state
(:class:`~srb_env.sim.rigid_body.StateRecord`), the step's problem
(:class:`ContactProblem`), the cost scaling (:class:`CostScaling`) and the stance
(:class:`StanceData`). Like the integrator they receive them as plain tuples,
``tuple(record)``, and rebuild them with ``Record(*values)`` (see
:mod:`srb_env.sim.rigid_body`): a wiring slip is then an attribute or arity error, not a
silently swapped array.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import inner_kernel
from srb_env.sim.rigid_body import BodyRecord, StateRecord
from srb_env.spatial import cross_one, mat3_mul, mat3_tvec, mat3_vec

#: prepare_qp's return codes.
READY, NEW_GEOMETRY, NO_CONTACT, NON_FINITE = range(4)


class ContactProblem(NamedTuple):
    """One step's inputs of the contact QP (see ``ContactQp.solve``).

    Attributes:
        qdd_des: (6,) desired (dv/dt, dw/dt), world frame (m/s^2, rad/s^2).
        points_m: (N, 3) contact points, world frame (m).
        active: (N,) bool, the points in stance.
        normals: (N, 3) terrain normals at the points.
        external_wrench: (6,) extra wrench (N, N m about the COM), world frame.
    """

    qdd_des: np.ndarray
    points_m: np.ndarray
    active: np.ndarray
    normals: np.ndarray
    external_wrench: np.ndarray


class CostScaling(NamedTuple):
    """The constants of the scaled cost.

    Attributes:
        reg: w_l / w_a, the relative weight of ||lambda||^2.
        cost_scale: k, the factor on the scaled cost (P's diagonal).
        yaw_scale: sqrt(w_yaw), the factor on the yaw row (world z angular acceleration)
            of A and of the error ``c - qdd_des``: its squared error weighs w_yaw
            (``ContactQpSettings.yaw_weight``; 1: the supplement's cost).
    """

    reg: float
    cost_scale: float
    yaw_scale: float = 1.0


class StanceData(NamedTuple):
    """The QP data of one stance: its geometry, its stacked maps and OSQP's buffers.

    Attributes:
        active: (N,) bool, the active points the maps were built for.
        points_m: (N, 3) the points they were built for (NaN: never equal, no stance yet).
        normals: (N, 3) the normals they were built for.
        maps: (12 + 3N, n) stacked maps of the active edge weights
            (:func:`srb_env.sim.friction_geometry.stance_maps`); rows 3-5 rewritten per step.
        triu_rows, triu_cols: (n (n + 1) / 2,) int64, P's upper-triangle entries in
            OSQP's CSC order.
        scale: (n,) receives the Jacobi scales d.
        p_values: (n (n + 1) / 2 + 1,) receives P's entries (the last, the fixed
            variable's, is left alone).
        lin: (n + 1,) receives q (the last entry, the fixed variable's, is left alone).
    """

    active: np.ndarray
    points_m: np.ndarray
    normals: np.ndarray
    maps: np.ndarray
    triu_rows: np.ndarray
    triu_cols: np.ndarray
    scale: np.ndarray
    p_values: np.ndarray
    lin: np.ndarray


@inner_kernel
def free_acceleration(
    body: BodyRecord, state: StateRecord, wrench: np.ndarray, out: np.ndarray
) -> None:
    """c = M^-1 (w_ext - b) into ``out`` (6,): the acceleration with zero contact force.

    The terms of :func:`srb_env.sim.rigid_body.bias_wrench`: gravity and the gyroscopic
    torque w x I_w w, with I_w = R I_b R^T applied through body-frame products.

    Args:
        body, state: the body and its state (records).
        wrench: (6,) external wrench (N, N m about the COM), world frame.
        out: (6,) receives (dv/dt m/s^2, dw/dt rad/s^2), world frame.
    """
    rot, w = state.rotation, state.angular_velocity_radps
    mom = mat3_vec(rot, mat3_vec(body.inertia_body_kgm2, mat3_tvec(rot, w)))
    gyroscopic = cross_one(w, mom)
    tau = np.empty(3)
    for i in range(3):  # (element loops compile faster than slices and array expressions)
        tau[i] = wrench[3 + i] - gyroscopic[i]
        out[i] = wrench[i] / body.mass_kg
    out[2] -= body.gravity_mps2
    angular = mat3_vec(rot, mat3_vec(body.inertia_body_inv, mat3_tvec(rot, tau)))
    for i in range(3):
        out[3 + i] = angular[i]


@njit(cache=True)
def prepare_qp(
    body: tuple, state: tuple, problem: tuple, cost: tuple, stance: tuple, free: np.ndarray
) -> int:
    """One QP step's data in one call: :func:`free_acceleration` into ``free``, then, if
    the problem's stance geometry is the stance data's (:func:`same_active_geometry`),
    :func:`qp_data` into the stance's buffers.

    Args:
        body, state, problem, cost, stance: ``tuple()`` of a BodyRecord, StateRecord,
            ContactProblem, CostScaling and StanceData.
        free: (6,) receives the free acceleration c.

    Returns:
        ``NEW_GEOMETRY`` (the caller rebuilds the stance data and calls again),
        ``NO_CONTACT``, ``NON_FINITE`` (q is not finite) or ``READY``.
    """
    body_r, state_r = BodyRecord(*body), StateRecord(*state)
    problem_r, stance_r = ContactProblem(*problem), StanceData(*stance)
    free_acceleration(body_r, state_r, problem_r.external_wrench, free)
    if not same_active_geometry(problem_r, stance_r):
        return NEW_GEOMETRY
    if stance_r.maps.shape[1] == 0:
        return NO_CONTACT
    if not qp_data(body_r, state_r, free, problem_r.qdd_des, CostScaling(*cost), stance_r):
        return NON_FINITE
    return READY


@inner_kernel
def cost_weighted(
    acc_map: np.ndarray, free: np.ndarray, qdd_des: np.ndarray, yaw_scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``W^1/2 A``, ``W^1/2 c`` and ``W^1/2 qdd_des`` for ``W^1/2 = diag(1, 1, 1, 1, 1,
    yaw_scale)``: the cost's weights on the acceleration rows, as new arrays (the maps
    stay unweighted: the accelerations and wrenches are computed from them).

    Args:
        acc_map: (6, n) A (``maps[:6]``).
        free: (6,) free acceleration c.
        qdd_des: (6,) desired acceleration.
        yaw_scale: ``CostScaling.yaw_scale``.
    """
    rows, base, goal = acc_map.copy(), free.copy(), qdd_des.copy()
    for j in range(rows.shape[1]):
        rows[5, j] *= yaw_scale
    base[5] *= yaw_scale
    goal[5] *= yaw_scale
    return rows, base, goal


@inner_kernel
def qp_data(
    body: BodyRecord,
    state: StateRecord,
    free: np.ndarray,
    qdd_des: np.ndarray,
    cost: CostScaling,
    stance: StanceData,
) -> bool:
    """OSQP's P and q of the Jacobi-scaled problem (module docstring), written in place,
    with A and ``c - qdd_des`` weighted by ``W^1/2 = diag(1, 1, 1, 1, 1, yaw_scale)``.

    Fills the per-step rows 3-5 of ``A = maps[:6]`` (the angular acceleration per unit
    edge weight, ``[-I_w^-1 [p]x, I_w^-1] [E; c x e]``: row r of -I_w^-1 [p]x is p x r),
    the Jacobi scales ``d_j = (|A_j|^2 + reg)^-1/2``, the upper triangle of
    ``P = k D (A^T A + reg I) D`` (diagonal exactly k) and ``q = k D A^T (c - qdd_des)``.

    Args:
        body, state: the body and its state (I_b^-1, COM position p, rotation R).
        free: (6,) free acceleration c.
        qdd_des: (6,) desired acceleration.
        cost: reg, k and the yaw row's factor.
        stance: the stance's maps (rows 3-5 overwritten) and buffers (scale, p_values,
            lin written).

    Returns:
        False if q is not finite: any NaN or inf input reaches q (a non-finite column of A
        makes its scale 0 and its scaled column NaN), and P's entries are cosines of
        scaled columns, bounded by 1 when q is finite.
    """
    rotation, position = state.rotation, state.position_m
    maps, scale, lin, p_values = stance.maps, stance.scale, stance.lin, stance.p_values
    k_cost = cost.cost_scale
    inv_inertia = mat3_mul(mat3_mul(rotation, body.inertia_body_inv), rotation.T)
    n = maps.shape[1]
    p0, p1, p2 = position[0], position[1], position[2]
    for r in range(3):
        r0, r1, r2 = inv_inertia[r, 0], inv_inertia[r, 1], inv_inertia[r, 2]
        row = (p1 * r2 - p2 * r1, p2 * r0 - p0 * r2, p0 * r1 - p1 * r0, r0, r1, r2)
        for j in range(n):
            acc = 0.0
            for k in range(6):
                acc += row[k] * maps[6 + k, j]
            maps[3 + r, j] = acc
    weighted, base, goal = cost_weighted(maps[:6], free, qdd_des, cost.yaw_scale)
    scaled = np.empty((6, n))
    total = 0.0
    for j in range(n):
        norm_sq = cost.reg
        for i in range(6):
            norm_sq += weighted[i, j] * weighted[i, j]
        scale[j] = norm_sq**-0.5
        acc = 0.0
        for i in range(6):
            scaled[i, j] = weighted[i, j] * scale[j]
            acc += (base[i] - goal[i]) * scaled[i, j]
        lin[j] = k_cost * acc
        total += lin[j]
    for e in range(len(stance.triu_rows)):
        i, j = stance.triu_rows[e], stance.triu_cols[e]
        if i == j:
            p_values[e] = k_cost  # d_j^2 (|A_j|^2 + reg) = 1 exactly
        else:
            acc = 0.0
            for k in range(6):
                acc += scaled[k, i] * scaled[k, j]
            p_values[e] = k_cost * acc
    return math.isfinite(total)


@njit(cache=True)
def contact_outputs(
    z: np.ndarray, maps: np.ndarray, scale: np.ndarray, free: np.ndarray, position_m: np.ndarray
) -> tuple[np.ndarray, bool]:
    """Acceleration, contact wrench and point forces of OSQP's solution z.

    The weights are ``lambda = d max(z, 0)`` (the last entry of z, the fixed variable,
    dropped): clipping to the bound z >= 0 makes any finite iterate feasible.

    Args:
        z: (n + 1,) OSQP's solution (scaled weights).
        maps: (12 + 3N, n) the stance's stacked maps (``StanceData.maps``).
        scale: (n,) its Jacobi scales d (``StanceData.scale``).
        free: (6,) free acceleration.
        position_m: (3,) COM position p.

    Returns:
        (12 + 3N,) packed: qdd (6, world frame), contact wrench (6: force N and torque
        about the COM N m, ``Mo - p x F`` from the moment Mo about the world origin), the
        point forces (3N, N); and whether qdd is finite.
    """
    n = maps.shape[1]
    weights = np.empty(n)
    for j in range(n):
        weights[j] = max(z[j], 0.0) * scale[j]
    outputs = np.zeros(maps.shape[0])
    for i in range(maps.shape[0]):
        for j in range(n):
            outputs[i] += maps[i, j] * weights[j]
    for i in range(6):  # (element loops compile faster than slices)
        outputs[i] += free[i]
    moment = cross_one(position_m, outputs[6:9].copy())
    for i in range(3):
        outputs[9 + i] -= moment[i]
    finite = True
    for i in range(6):
        finite &= math.isfinite(outputs[i])
    return outputs, finite


@inner_kernel
def same_active_geometry(problem: ContactProblem, stance: StanceData) -> bool:
    """Whether the problem's active flags and its active points' positions and normals
    equal those the stance data were built for, exactly (inactive points may differ)."""
    active, points, normals = problem.active, problem.points_m, problem.normals
    for i in range(len(active)):
        if active[i] != stance.active[i]:
            return False
        if active[i]:
            for k in range(3):
                if points[i, k] != stance.points_m[i, k] or normals[i, k] != stance.normals[i, k]:
                    return False
    return True
