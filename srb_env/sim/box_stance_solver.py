"""The box-QP driver of the contact QP: one compiled call per QP step.

The alternative to :mod:`srb_env.sim.osqp_stance_solver` (``ContactQpSettings.solver =
"box"``): the same problem (docs/simulation.md, "Contact QP") solved exactly by
:func:`srb_env.sim.box_qp.solve_box_qp`, with the existing kernels around it
(docs/box-qp.md): :func:`~srb_env.sim.contact_qp_kernels.free_acceleration`, the stance
geometry cached while the active points and their normals are unchanged
(:func:`~srb_env.sim.friction_geometry.stance_maps`), A's angular rows from
:func:`~srb_env.sim.contact_qp_kernels.qp_data`, and
:func:`~srb_env.sim.contact_qp_kernels.contact_outputs`. Everything is compiled, so the
whole step, :func:`solve_box_contact`, is callable from other kernels (the compiled policy
step, :mod:`srb_env.sim.policy_step`) as well as from ``ContactQp``.

The state it keeps between steps is a :class:`BoxStanceCache` of fixed-size buffers: the
geometry the maps were built for, the maps, and one warm start (the last ``bound_state``)
per set of active points, indexed by the set's bit mask. A flight (no active point) and a
fallback restart the warm starts cold, as the OSQP path does; the warm start changes only
the iteration count, never the minimiser (the problem is strictly convex).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.sim.box_qp import BoxQp, BoxQpSettings, BoxQpStatus, solve_box_qp
from srb_env.sim.contact_qp_kernels import (
    ContactProblem,
    CostScaling,
    StanceData,
    contact_outputs,
    cost_weighted,
    free_acceleration,
    qp_data,
    same_active_geometry,
)
from srb_env.sim.friction_geometry import EDGES_PER_POINT, stance_maps
from srb_env.sim.rigid_body import BodyRecord, StateRecord

#: :func:`solve_box_contact`'s outcome codes (``ContactQp`` maps them to ``QpOutcome``).
#: ``BAD_INPUT``: a non-finite input (the caller raises, naming it).
SOLVED, NO_CONTACT, PROJECTED, BALLISTIC, BAD_INPUT = range(5)

_CONVERGED = int(BoxQpStatus.CONVERGED)
_MAX_ITER = int(BoxQpStatus.MAX_ITER)
_STALLED = int(BoxQpStatus.STALLED)


class BoxContactSettings(NamedTuple):
    """The constants of the box path.

    Attributes:
        friction_mu: friction coefficient of the pyramids.
        reg: w_l / w_a, the relative weight of ||lambda||^2.
        solver: the box solver's settings.
        edge_limit_n: the upper bound of every pyramid edge's weight (N; inf: none,
            ``ContactQpSettings.max_normal_force_n``).
        yaw_scale: sqrt(w_yaw), the factor on the cost's yaw row
            (``ContactQpSettings.yaw_weight``; 1: the supplement's cost).
    """

    friction_mu: float
    reg: float
    solver: BoxQpSettings
    edge_limit_n: float
    yaw_scale: float = 1.0


class BoxStanceCache(NamedTuple):
    """The box path's state between QP steps, in fixed-size buffers (N contact points).

    Attributes:
        active: (N,) bool, the active points the maps were built for.
        points_m: (N, 3) their points (NaN: never equal, the first step builds).
        normals: (N, 3) their normals.
        maps: (12 + 3N, 4N) the stacked maps of the active edges in the first ``n_var``
            columns (:func:`srb_env.sim.friction_geometry.stance_maps`).
        n_var: (1,) int64, the number of columns in use (4 x active points).
        warm: (2^N, 4N) int8, per set of active points (bit i for point i) the last
            ``bound_state`` (zeros: cold).
    """

    active: np.ndarray
    points_m: np.ndarray
    normals: np.ndarray
    maps: np.ndarray
    n_var: np.ndarray
    warm: np.ndarray

    @classmethod
    def empty(cls, n_points: int) -> BoxStanceCache:
        """Buffers for ``n_points`` contact points, no stance built, cold warm starts."""
        n_edges = EDGES_PER_POINT * n_points
        return cls(
            np.zeros(n_points, dtype=bool),
            np.full((n_points, 3), np.nan),
            np.full((n_points, 3), np.nan),
            np.zeros((12 + 3 * n_points, n_edges)),
            np.zeros(1, dtype=np.int64),
            np.zeros((2**n_points, n_edges), dtype=np.int8),
        )


@njit(cache=True)
def _inputs_finite(problem: ContactProblem, state: StateRecord) -> bool:
    """Every entry ``ContactQp`` checks by name is finite (all but the active flags)."""
    return (
        np.isfinite(problem.qdd_des).all()
        and np.isfinite(problem.external_wrench).all()
        and np.isfinite(problem.points_m).all()
        and np.isfinite(problem.normals).all()
        and np.isfinite(state.position_m).all()
        and np.isfinite(state.rotation).all()
        and np.isfinite(state.linear_velocity_mps).all()
        and np.isfinite(state.angular_velocity_radps).all()
    )


@njit(cache=True)
def _rebuild(problem: ContactProblem, mu: float, mass_kg: float, cache: BoxStanceCache) -> None:
    """The stance's maps for the problem's active points and normals, into the cache."""
    maps = stance_maps(problem.points_m, problem.normals, problem.active, mu, mass_kg)
    n = maps.shape[1]
    for i in range(maps.shape[0]):  # (element loops compile faster than slices)
        for j in range(n):
            cache.maps[i, j] = maps[i, j]
    cache.n_var[0] = n
    for i in range(len(problem.active)):
        cache.active[i] = problem.active[i]
        for k in range(3):
            cache.points_m[i, k] = problem.points_m[i, k]
            cache.normals[i, k] = problem.normals[i, k]


@njit(cache=True)
def solve_box_contact(  # noqa: C901 (one QP step: cache, data, solve, outputs)
    body: BodyRecord,
    state: StateRecord,
    problem: ContactProblem,
    settings: BoxContactSettings,
    cache: BoxStanceCache,
) -> tuple[np.ndarray, int, int, int]:
    """One contact-QP step on the box path.

    Args:
        body, state: the body and its state.
        problem: the step's inputs (desired acceleration, points, active flags, normals,
            external wrench).
        settings: friction, regulariser, box-solver settings.
        cache: the stance cache and warm starts, updated in place.

    Returns:
        (outputs, outcome, box_status, iterations): outputs (12 + 3N,) packed as
        :func:`~srb_env.sim.contact_qp_kernels.contact_outputs` (acceleration (6,),
        contact wrench (6,), point forces (3N,)); outcome one of ``SOLVED``,
        ``NO_CONTACT``, ``PROJECTED``, ``BALLISTIC``, ``BAD_INPUT``; the box solver's
        status (-1 when it was not called); its iterations (Cholesky factorisations).
    """
    n_rows = cache.maps.shape[0]
    free = np.empty(6)
    free_acceleration(body, state, problem.external_wrench, free)
    if not same_active_geometry(problem, _stance(cache, np.empty(0), np.empty(0))):
        _rebuild(problem, settings.friction_mu, body.mass_kg, cache)
        if not same_active_geometry(problem, _stance(cache, np.empty(0), np.empty(0))):
            return _no_force(free, n_rows, BAD_INPUT)  # only a NaN compares unequal
    n = cache.n_var[0]
    if n == 0:
        if not np.isfinite(free).all():
            return _no_force(free, n_rows, BAD_INPUT)
        cache.warm[:, :] = 0  # after a flight the last bound states are stale
        return _no_force(free, n_rows, NO_CONTACT)
    mask = 0
    for i in range(len(problem.active)):
        if problem.active[i]:
            mask += 1 << i
    # qp_data fills A's angular rows (maps rows 3-5); the scales and q it also writes are
    # OSQP's and unused here (the box solver scales the problem itself).
    stance = _stance(cache, np.empty(n), np.empty(n + 1))
    cost = CostScaling(settings.reg, 1.0, settings.yaw_scale)
    if not qp_data(body, state, free, problem.qdd_des, cost, stance):
        cache.warm[mask, :] = 0
        if not _inputs_finite(problem, state):
            return _no_force(free, n_rows, BAD_INPUT)
        return _no_force(free, n_rows, BALLISTIC)  # an overflow of finite data
    maps = cache.maps[:, :n]
    rows, base, goal = cost_weighted(maps[:6], free, problem.qdd_des, settings.yaw_scale)
    qp = BoxQp(rows, base, goal, np.full(n, settings.edge_limit_n), settings.reg)
    result = solve_box_qp(qp, cache.warm[mask, :n].copy(), settings.solver)
    outputs, finite = contact_outputs(result.weights, maps, np.ones(n), free, state.position_m)
    status, iterations = result.status, result.iterations
    if status == _CONVERGED and finite:
        for j in range(n):  # (element loops compile faster than slices)
            cache.warm[mask, j] = result.bound_state[j]
        return outputs, SOLVED, status, iterations
    cache.warm[mask, :] = 0  # a fallback: the next solve starts cold
    if finite and (status == _MAX_ITER or status == _STALLED):
        return outputs, PROJECTED, status, iterations
    outputs = _no_force(free, n_rows, BALLISTIC)[0]
    return outputs, BALLISTIC, status, iterations


@njit(cache=True)
def _stance(cache: BoxStanceCache, scale: np.ndarray, lin: np.ndarray) -> StanceData:
    """The cache as the kernels' StanceData (its maps' columns in use; no OSQP buffers)."""
    no_index = np.zeros(0, np.int64)
    return StanceData(
        cache.active,
        cache.points_m,
        cache.normals,
        cache.maps[:, : cache.n_var[0]],
        no_index,
        no_index,
        scale,
        np.zeros(1),
        lin,
    )


@njit(cache=True)
def _no_force(free: np.ndarray, n_rows: int, outcome: int) -> tuple[np.ndarray, int, int, int]:
    """The outputs without contact force: the acceleration is the free one."""
    outputs = np.zeros(n_rows)
    for i in range(6):  # (element loops compile faster than slices)
        outputs[i] = free[i]
    return outputs, outcome, -1, 0
