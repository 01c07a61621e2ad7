"""Contact-force QP of the SRB simulation, solved with OSQP and updated in place.

The problem (DESIGN, "QP cost"), for contact points c_i with friction pyramids V_i:

    min_{qdd, lambda}  w_a ||qdd - qdd_des||^2 + w_l ||lambda||^2
    s.t.               M qdd + b = J^T V lambda + w_ext,    lambda >= 0

with ``M``, ``b`` from :mod:`srb_env.sim.rigid_body` (world-frame Newton-Euler, gravity in
``b``), ``lambda`` (N) the weights of the 4 unit edges of each pyramid, and
``J^T = [I_3; [c_i - p]x]`` per point. ``M`` is invertible, so the equality fixes

    qdd = M^-1 (G lambda + w_ext - b) = A lambda + c,    G = J^T V,  A = M^-1 G

and substituting gives the *same* problem in ``lambda`` alone, a dense 4N-variable QP with
box constraints only:

    min_lambda ||A lambda + c - qdd_des||^2 + (w_l / w_a) ||lambda||^2,   0 <= lambda <= u

Only the ratio ``w_l / w_a`` (1e-8 by default) decides the minimiser. Two exact rewrites
keep it and make the problem easy for OSQP. The variable is ``z_j = lambda_j / d_j`` with
the Jacobi scale ``d_j = 1 / sqrt(|A_j|^2 + w_l / w_a)`` (``A_j`` the j-th column): a
positive diagonal scaling maps the box onto a box, and it replaces OSQP's own (Ruiz)
equilibration, which OSQP re-runs on every matrix update (measured ~9x the cost of the
update without it). The cost is multiplied by ``k / (2 w_a)`` with ``k = _COST_SCALE``
(100, see there). In OSQP form (``0.5 z^T P z + q^T z``):

    P = k D (A^T A + (w_l / w_a) I) D  (diagonal exactly k),   q = k D A^T (c - qdd_des)

**Accuracy.** The Hessian's range has a condition number of about 1e4 (angular
accelerations per newton are ~10x the linear ones) and its 4N - 6 null-space directions
(internal forces) are held only by the 1e-8 regulariser, so ADMM alone converges slowly
(~40 iterations on average at eps 1e-5, hundreds in some steps). Instead, a loose ADMM run
(eps 1e-2) only identifies the active set and OSQP's *polishing* solves the
equality-constrained QP on that set, which is the exact optimum when the guess is right
(benchmark: total-wrench error ~1e-5 m g, point forces ~1e-6 m g). When polishing reports
failure (a wrong active-set guess: ~3% of the benchmark's steps, ~11% of a walk's), ADMM
first continues from its iterate to ``refine_eps`` (1e-3) and polishes again, which fixes
most guesses at a few iterations' cost; only if that polish fails too does ADMM go on to
the tight ``retry_eps`` (1e-6) without polishing (~160 iterations, ~5x a loose solve).
One extra variable fixed to 0 by ``l = u = 0`` keeps an active row in every problem: OSQP
skips polishing when no bound is active (double stance with all weights positive), which
would leave those steps at the loose tolerance.

Only the active points' edges are variables, with one OSQP instance per set of active
points, set up on its first use. Its sparsity pattern (dense upper triangle of P plus the
fixed variable, identity constraint matrix) and its bounds never change, so every step
only updates ``q`` and ``P`` in place and solves warm started from that instance's
previous solution.

Because the only constraints are bounds, clipping any finite iterate to ``[0, u]`` gives a
feasible point: every returned force lies inside its pyramid, and the returned acceleration
is recomputed from the clipped weights, so it always satisfies the Newton-Euler equation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from numba import njit

from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState
from srb_env.spatial import cross_one, mat3_mul, mat3_tvec, mat3_vec

#: Edges per friction pyramid.
EDGES_PER_POINT = 4


class QpOutcome(enum.Enum):
    """How the returned contact forces were obtained."""

    #: OSQP converged (status "solved"); weights clipped to the bounds (a ~eps_abs change).
    SOLVED = "solved"
    #: No active contact point: zero force is the exact solution; OSQP is not called.
    NO_CONTACT = "no_contact"
    #: Fallback. OSQP stopped early (max_iter, inaccurate): its finite iterate is projected
    #: onto the bounds, which is feasible, so forces stay in their cones. The next solve
    #: starts cold.
    PROJECTED = "projected"
    #: Fallback. No usable iterate (non-finite data or solution, solver error): zero contact
    #: force, i.e. a ballistic step. The next solve starts cold.
    BALLISTIC = "ballistic"


@dataclass(frozen=True)
class ContactQpSettings:
    """Problem weights and OSQP settings.

    The solver settings are the ones measured by ``benchmarks/qp_step.py`` (see
    docs/simulation.md): a loose ADMM run plus polishing, with one tight retry when
    polishing fails, keeps the total contact-wrench error against a high-accuracy bounded
    least-squares reference below 1e-4 of body weight with a mean of about 11 iterations.

    Attributes:
        friction_mu: friction coefficient mu (> 0); the pyramid edges make the angle
            atan(mu) with the normal (DESIGN: 1).
        max_contacts: number of contact points the QP is built for (2 feet x toe/heel).
        weight_acc: w_a, weight of ||qdd - qdd_des||^2 (DESIGN: 1e4).
        weight_lambda: w_l, weight of ||lambda||^2 in N^-2 (DESIGN: 1e-4).
        eps_abs, eps_rel: OSQP absolute/relative tolerances of the first ADMM run
            (Jacobi-scaled problem, see the module docstring); with polishing this run
            only has to identify the active set.
        max_iter: OSQP iteration cap per run; past it the PROJECTED fallback is used.
        check_termination: OSQP checks convergence every this many iterations.
        polishing: OSQP solution polishing (the exact solve on the active set).
        scaling: OSQP's Ruiz equilibration passes; 0 because the problem is scaled
            explicitly and OSQP would redo them on every update.
        refine_eps: tolerance (abs and rel) of the polished second run when the first
            polish fails; None to go straight to the ``retry_eps`` run.
        retry_eps: tolerance (abs and rel) of the retry when polishing fails; None for no
            retry (the loose ADMM iterate is then returned).
    """

    friction_mu: float = 1.0
    max_contacts: int = 4
    weight_acc: float = 1e4
    weight_lambda: float = 1e-4
    eps_abs: float = 1e-2
    eps_rel: float = 1e-2
    max_iter: int = 1000
    check_termination: int = 5
    polishing: bool = True
    scaling: int = 0
    refine_eps: float | None = 1e-3
    retry_eps: float | None = 1e-6

    def __post_init__(self) -> None:
        if not (np.isfinite(self.friction_mu) and self.friction_mu > 0):
            raise ValueError(f"friction_mu must be finite and > 0, got {self.friction_mu}")
        if self.max_contacts < 1:
            raise ValueError(f"max_contacts must be >= 1, got {self.max_contacts}")
        for name in ("weight_acc", "weight_lambda", "eps_abs", "eps_rel"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("refine_eps", "retry_eps"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be None or finite and > 0, got {value}")
        for name in ("max_iter", "check_termination"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.scaling < 0:
            raise ValueError(f"scaling must be >= 0, got {self.scaling}")


class ContactSolution(NamedTuple):
    """Result of one contact QP (a named tuple: built twice per env step, and a frozen
    dataclass costs several times as much to construct).

    Attributes:
        forces_n: (N, 3) contact force per point, world frame, N (zero for inactive points).
        acceleration: (6,) resulting qdd = (dv/dt m/s^2, dw/dt rad/s^2), world frame.
        contact_wrench: (6,) total contact wrench G lambda (force N, torque about the COM
            N m), world frame; ``M acceleration + b = contact_wrench + external wrench``.
        outcome: how the forces were obtained (see :class:`QpOutcome`).
        status: OSQP's status string ("solved", "maximum iterations reached", ...), or
            the outcome's name when OSQP was not called or failed.
        iterations: OSQP iterations (0 when not called).
    """

    forces_n: np.ndarray
    acceleration: np.ndarray
    contact_wrench: np.ndarray
    outcome: QpOutcome
    status: str
    iterations: int

    @property
    def fallback(self) -> bool:
        """True when the forces are a fallback (PROJECTED or BALLISTIC), not the optimum."""
        return self.outcome in (QpOutcome.PROJECTED, QpOutcome.BALLISTIC)


@njit(cache=True)
def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t1, t2), each (N, 3), with (t1, t2, n) right-handed orthonormal.

    t1 is world x projected onto the tangent plane (world y where n is close to x), so on
    flat ground the pyramid edges point along +-x and +-y.

    Args:
        normals: (N, 3) unit normals.
    """
    t1 = np.empty_like(normals)
    t2 = np.empty_like(normals)
    for i in range(normals.shape[0]):
        n = normals[i]
        ref = np.zeros(3)
        ref[1 if abs(n[0]) > 0.9 else 0] = 1.0
        t1[i] = ref - (ref @ n) * n
        t1[i] /= math.sqrt(np.sum(t1[i] * t1[i]))
        t2[i] = cross_one(n, t1[i])
    return t1, t2


@njit(cache=True)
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
    for i in range(normals.shape[0]):
        edges[i, 0] = (normals[i] + mu * t1[i]) / norm
        edges[i, 1] = (normals[i] - mu * t1[i]) / norm
        edges[i, 2] = (normals[i] + mu * t2[i]) / norm
        edges[i, 3] = (normals[i] - mu * t2[i]) / norm
    return edges


@njit(cache=True)
def stance_maps(
    points_m: np.ndarray, normals: np.ndarray, active: np.ndarray, mu: float, mass_kg: float
) -> np.ndarray:
    """The stacked maps of the active points' edge weights (``ContactQp``), (12 + 3N, 4 A).

    Rows 0-2: ``E / m`` (linear acceleration per unit weight); rows 3-5: zero (the angular
    acceleration, filled per step by :func:`qp_data`); rows 6-8: E (force); rows 9-11:
    ``c_i x e_ik`` (moment about the world origin); rows 12 + 3i..: the force of point i.

    Args:
        points_m: (N, 3) contact points, world frame (m).
        normals: (N, 3) terrain normals at them (normalised here).
        active: (N,) bool, the A active points.
        mu: friction coefficient.
        mass_kg: body mass m.
    """
    index = np.flatnonzero(active)
    unit = np.empty((len(index), 3))
    for col in range(len(index)):
        n = normals[index[col]]
        unit[col] = n / math.sqrt(np.sum(n * n))
    edges = friction_pyramid(unit, mu)
    maps = np.zeros((12 + 3 * len(active), EDGES_PER_POINT * len(index)))
    for col in range(len(index)):
        point = index[col]
        for k in range(EDGES_PER_POINT):
            j = EDGES_PER_POINT * col + k
            edge = edges[col, k]
            maps[0:3, j] = edge / mass_kg
            maps[6:9, j] = edge
            maps[9:12, j] = cross_one(points_m[point], edge)
            maps[12 + 3 * point : 15 + 3 * point, j] = edge
    return maps


def contact_wrench_map(
    position_m: np.ndarray, points_m: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """G = J^T V, (6, 4N): wrench about the COM per unit weight of each pyramid edge.

    Column 4i+k is ``(e_ik, (c_i - p) x e_ik)``.

    Args:
        position_m: (3,) COM position p, world frame.
        points_m: (N, 3) contact points c_i, world frame.
        edges: (N, 4, 3) unit edge directions.
    """
    lever = np.broadcast_to((points_m - position_m)[:, None, :], edges.shape)
    out = np.empty((6, edges.shape[0] * EDGES_PER_POINT))
    out[:3] = edges.reshape(-1, 3).T
    out[3:] = _cross_rows(lever.reshape(-1, 3), edges.reshape(-1, 3)).T
    return out


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (K, 3) arrays (faster than np.cross for small K)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


class _StanceSolver:
    """An OSQP instance set up once for one set of active points.

    Its variables are the z of the active points' edges (n) plus the variable fixed to 0
    that keeps polishing on (module docstring); the bounds [0, inf) and [0, 0] never
    change, so only q and P are updated.

    Args:
        n_var: 4 x the number of active points.
        settings: the QP's settings.
    """

    def __init__(self, n_var: int, settings: ContactQpSettings):
        # Upper-triangle entries (row, column) of the (n_var, n_var) Hessian in OSQP's CSC
        # order (column by column, rows 0..j).
        cols, rows = np.nonzero(np.tril(np.ones((n_var, n_var))))
        self.triu_rows, self.triu_cols = np.ascontiguousarray(rows), np.ascontiguousarray(cols)
        # OSQP's data, updated in place; the fixed variable's P entry stays 1, q entry 0.
        self.p_values = np.ones(len(rows) + 1)
        self.lin = np.zeros(n_var + 1)
        upper = np.full(n_var + 1, _OSQP_INFTY)
        upper[n_var] = 0.0
        # The initial P only fixes the pattern: every entry must be non-zero.
        p_init = np.eye(n_var + 1)
        p_init[:n_var, :n_var] += np.triu(np.ones((n_var, n_var))) + n_var * np.eye(n_var)
        self.osqp = osqp.OSQP()
        self.osqp.setup(
            P=sp.csc_matrix(p_init),
            q=self.lin,
            A=sp.identity(n_var + 1, format="csc"),
            l=np.zeros(n_var + 1),
            u=upper,
            eps_abs=settings.eps_abs,
            eps_rel=settings.eps_rel,
            max_iter=settings.max_iter,
            check_termination=settings.check_termination,
            polishing=settings.polishing,
            scaling=settings.scaling,
            warm_starting=True,
            verbose=False,
        )
        # The extension-level solver: OSQP.solve() rebuilds a namespace of ~30 info fields
        # per call (measured 25 us of a 50 us solve here); the calls made on it are the
        # same update/solve API without that wrapper.
        self.ext = self.osqp._solver
        # The loose, refine and retry settings, swapped in by update_settings
        # (get_settings returns the solver's own object, hence the copies).
        self.loose_settings = self._copy_settings()
        self.refine_settings = self.retry_settings = None
        if settings.polishing and settings.refine_eps is not None:
            self.refine_settings = self._copy_settings()
            self.refine_settings.eps_abs = self.refine_settings.eps_rel = settings.refine_eps
        if settings.polishing and settings.retry_eps is not None:
            self.retry_settings = self._copy_settings()
            self.retry_settings.eps_abs = self.retry_settings.eps_rel = settings.retry_eps
            # ADMM at the tight tolerance is accurate by itself (benchmark: ~1e-4 m g);
            # polishing after it picked wrong active sets (4e-3 m g).
            self.retry_settings.polishing = 0
        #: What follows a failed polish, in order (see ContactQp.solve).
        self.fallback_stages = tuple(
            s for s in (self.refine_settings, self.retry_settings) if s is not None
        )
        self.cold_start_next = True

    def _copy_settings(self):
        """An independent copy of the solver's OSQP settings object."""
        current = self.ext.get_settings()
        out = self.osqp.ext.OSQPSettings()
        for name in type(out).__dict__:
            if not name.startswith("_"):
                setattr(out, name, getattr(current, name))
        return out

    def cold_start(self) -> None:
        """Start the next ADMM run from zero, with OSQP's initial rho.

        Restoring rho matters: after an extreme problem the adapted rho can stall the next
        ordinary solve for hundreds of iterations (found by the fallback tests).
        """
        size = len(self.lin)
        self.ext.warm_start(np.zeros(size), np.zeros(size))
        self.ext.update_rho(_OSQP_DEFAULT_RHO)
        self.cold_start_next = False


class ContactQp:
    """The contact QP for one SRB, set up once per stance type and re-solved every step.

    Only the active points' edges are variables: one OSQP instance per set of active
    points (both feet, left, right, ...), each set up on first use and then only updated,
    so single stance solves a problem half the size (measured: OSQP's solve 11 instead of
    22 us). Each instance is warm started from its own previous solution.

    Per-step work is kept to a few small dense products (see docs/simulation.md for the
    profile): the pyramid edges ``E`` and the moments ``c_i x e_ik`` about the world origin
    depend only on the active points and their normals, which are fixed for a whole
    stance, so they are cached, and the angular rows of ``A`` are one product
    ``[-I_w^-1 [p]x, I_w^-1] [E; c x e]``; the 3x3 maths runs on plain floats.

    Args:
        params: the body's inertial parameters.
        settings: weights, friction and OSQP settings.
    """

    def __init__(self, params: RigidBodyParams, settings: ContactQpSettings | None = None):
        self.params = params
        self.settings = settings = settings or ContactQpSettings()
        self._reg = settings.weight_lambda / settings.weight_acc
        self._solvers: dict[tuple[bool, ...], _StanceSolver] = {}
        # Cache of the stance geometry (see the class docstring), keyed on its inputs: the
        # active flags and the active points and normals (inactive ones may move freely).
        n_pts = settings.max_contacts
        self._key_active = np.zeros(n_pts, dtype=bool)
        self._key_points = np.full((n_pts, 3), np.nan)  # NaN: never equal, first call builds
        self._key_normals = np.full((n_pts, 3), np.nan)
        self._scale = np.zeros(0)
        self._free = np.zeros(6)
        self._solver: _StanceSolver | None = None  # None: no active point
        # Every linear map of the active weights the step needs, stacked so that one
        # product gives all outputs; (12 + 3N, 4 x active points), rebuilt per stance:
        #   rows 0-5    A = M^-1 G; rows 0-2 (E / m) per stance, rows 3-5 per step
        #   rows 6-11   S = [E; c_i x e_ik]: total force and moment about the world origin
        #               (the moment about the COM is Mo - p x F)
        #   rows 12-    V: the point forces, stacked (zero rows for inactive points)
        self._maps = np.zeros((12 + 3 * settings.max_contacts, 0))
        # prepare_qp's arguments: the body's constants, and the current stance's maps and
        # OSQP data (empty ones without contact).
        self._body = (
            params.mass_kg,
            params.gravity_mps2,
            params.inertia_body_kgm2,
            params.inertia_body_inv,
        )
        no_index = np.zeros(0, dtype=np.int64)
        self._no_stance = (
            self._maps,
            no_index,
            no_index,
            self._reg,
            _COST_SCALE,
            self._scale,
            np.zeros(1),
            np.zeros(1),
        )
        self._stance = self._no_stance

    def solve(
        self,
        state: RigidBodyState,
        qdd_des: np.ndarray,
        points_m: np.ndarray,
        active: np.ndarray,
        normals: np.ndarray,
        external_wrench: np.ndarray | None = None,
    ) -> ContactSolution:
        """Contact forces whose acceleration best matches ``qdd_des``.

        Args:
            state: current SRB state.
            qdd_des: (6,) desired (dv/dt, dw/dt), world frame, m/s^2 and rad/s^2.
            points_m: (N, 3) contact point positions, world frame, N = max_contacts.
            active: (N,) bool, True for points in stance (only they may push).
            normals: (N, 3) unit terrain normals at the points, world frame (need not be
                exactly unit: they are normalised).
            external_wrench: (6,) extra wrench (force N, torque about COM N m), world
                frame, e.g. a push; None for none.

        Returns:
            The solution; never contains NaN (see :class:`QpOutcome` for the fallbacks).

        Raises:
            ValueError: on wrong shapes or non-finite inputs.
        """
        qdd_des = np.asarray(qdd_des, dtype=float)
        points_m = np.asarray(points_m, dtype=float)
        normals = np.asarray(normals, dtype=float)
        active = np.asarray(active, dtype=bool)
        wrench = _ZERO6 if external_wrench is None else _read_only(external_wrench)
        self._check_shapes(qdd_des, points_m, active, normals, wrench)

        free = self._free
        code = self._prepare(state, qdd_des, points_m, active, normals, wrench)
        if code == _NEW_GEOMETRY:
            self._update_geometry(points_m, active, normals)
            code = self._prepare(state, qdd_des, points_m, active, normals, wrench)
            if code == _NEW_GEOMETRY:  # only a NaN compares unequal to itself
                code = _NON_FINITE
        if code == _NO_CONTACT:
            if not np.isfinite(free).all():
                self._raise_non_finite(state, qdd_des, points_m, normals, wrench)
            self.reset()  # after a flight the last solutions are stale warm starts
            return self._zero_force(free.copy(), QpOutcome.NO_CONTACT, "no_contact")
        if code == _NON_FINITE:
            self._raise_non_finite(state, qdd_des, points_m, normals, wrench)
            return self._ballistic(free.copy(), "non-finite QP data (overflow)")

        solver, scale = self._solver, self._scale
        ext = solver.ext
        ext.update_data_vec(solver.lin, None, None)  # positional: cheaper for pybind
        ext.update_data_mat(solver.p_values, None, None, None)
        cold = solver.cold_start_next
        if cold:
            solver.cold_start()
        ext.solve()
        info = ext.info
        status_val, polished, iterations = info.status_val, info.status_polish, info.iter
        if status_val != _SOLVED and not cold:
            # A warm start far from this problem's optimum (after a stance switch or an
            # extreme step) can stall ADMM; one cold retry recovers those cases.
            solver.cold_start()
            ext.solve()
            info = ext.info
            status_val, polished = info.status_val, info.status_polish
            iterations += info.iter
        if status_val == _SOLVED and polished != _POLISH_SUCCESS and solver.fallback_stages:
            # Polishing guessed a wrong active set: the loose iterate is not accurate
            # enough, so ADMM goes on from it, first to refine_eps with another polish,
            # then (if that polish fails too) to the tight retry_eps.
            for stage in solver.fallback_stages:
                ext.update_settings(stage)
                ext.solve()
                info = ext.info
                status_val, polished = info.status_val, info.status_polish
                iterations += info.iter
                if status_val != _SOLVED or polished == _POLISH_SUCCESS:
                    break
            ext.update_settings(solver.loose_settings)
        z = ext.solution.x
        if status_val == _SOLVED:
            outcome = QpOutcome.SOLVED
        elif status_val in _USABLE_ITERATE and np.isfinite(z).all():
            outcome = QpOutcome.PROJECTED
            solver.cold_start_next = True  # a poor iterate is a poor warm start
        else:
            return self._ballistic(free.copy(), info.status)
        outputs, finite = contact_outputs(z, scale, self._maps, free, state.position_m)
        if not finite:
            return self._ballistic(free.copy(), info.status)
        return ContactSolution(
            outputs[12:].reshape(-1, 3),
            outputs[:6],
            outputs[6:12],
            outcome,
            info.status,
            int(iterations),
        )

    def _prepare(self, state, qdd_des, points_m, active, normals, wrench) -> int:
        """The free acceleration and, if the stance geometry is the cached one, OSQP's data
        (:func:`prepare_qp`); returns its code."""
        return prepare_qp(
            *self._body,
            state.position_m,
            state.rotation,
            state.angular_velocity_radps,
            wrench,
            qdd_des,
            points_m,
            active,
            normals,
            self._key_active,
            self._key_points,
            self._key_normals,
            *self._stance,
            self._free,
        )

    def _update_geometry(
        self, points_m: np.ndarray, active: np.ndarray, normals: np.ndarray
    ) -> None:
        """Switch solver and rebuild the stacked maps for new active points or normals."""
        self._key_active[:] = active
        self._key_points[:] = points_m
        self._key_normals[:] = normals
        mask = tuple(active.tolist())
        n_active = sum(mask)
        if n_active == 0:
            self._solver = None
            self._stance = self._no_stance
            return
        solver = self._solvers.get(mask)
        if solver is None:
            solver = self._solvers[mask] = _StanceSolver(EDGES_PER_POINT * n_active, self.settings)
        self._solver = solver
        maps = stance_maps(
            points_m, normals, active, self.settings.friction_mu, self.params.mass_kg
        )
        self._maps = maps
        self._scale = np.empty(maps.shape[1])
        self._stance = (
            maps,
            solver.triu_rows,
            solver.triu_cols,
            self._reg,
            _COST_SCALE,
            self._scale,
            solver.p_values,
            solver.lin,
        )

    def _ballistic(self, free: np.ndarray, status: str) -> ContactSolution:
        if self._solver is not None:
            self._solver.cold_start_next = True
        return self._zero_force(free, QpOutcome.BALLISTIC, status)

    def _zero_force(self, free: np.ndarray, outcome: QpOutcome, status: str) -> ContactSolution:
        """The solution without contact force: the acceleration is the free one."""
        n_pts = self.settings.max_contacts
        return ContactSolution(np.zeros((n_pts, 3)), free, np.zeros(6), outcome, status, 0)

    def reset(self) -> None:
        """Forget the warm starts (e.g. at an episode reset): the next solves start cold."""
        for solver in self._solvers.values():
            solver.cold_start_next = True

    def _check_shapes(self, qdd_des, points_m, active, normals, wrench) -> None:
        n_pts = self.settings.max_contacts
        if (
            qdd_des.shape != (6,)
            or points_m.shape != (n_pts, 3)
            or active.shape != (n_pts,)
            or normals.shape != (n_pts, 3)
            or wrench.shape != (6,)
        ):
            raise ValueError(
                f"expected shapes qdd_des (6,), points_m ({n_pts}, 3), active ({n_pts},), "
                f"normals ({n_pts}, 3), external_wrench (6,); got {qdd_des.shape}, "
                f"{points_m.shape}, {active.shape}, {normals.shape}, {wrench.shape}"
            )

    @staticmethod
    def _raise_non_finite(state, qdd_des, points_m, normals, wrench) -> None:
        """Raise naming the first non-finite input; return if all are finite (overflow)."""
        for name, arr in (
            ("qdd_des", qdd_des),
            ("points_m", points_m),
            ("normals", normals),
            ("external_wrench", wrench),
            ("state.position_m", state.position_m),
            ("state.rotation", state.rotation),
            ("state.linear_velocity_mps", state.linear_velocity_mps),
            ("state.angular_velocity_radps", state.angular_velocity_radps),
        ):
            if not np.isfinite(arr).all():
                raise ValueError(f"{name} must be finite, got {arr}")


@njit(cache=True)
def free_acceleration(
    mass_kg: float,
    gravity_mps2: float,
    inertia_body_kgm2: np.ndarray,
    inertia_body_inv: np.ndarray,
    rotation: np.ndarray,
    angular_velocity_radps: np.ndarray,
    wrench: np.ndarray,
    out: np.ndarray,
) -> None:
    """c = M^-1 (w_ext - b) into ``out`` (6,): the acceleration with zero contact force.

    The terms of :func:`srb_env.sim.rigid_body.bias_wrench`: gravity and the gyroscopic
    torque w x I_w w, with I_w = R I_b R^T applied through body-frame products.

    Args:
        mass_kg, gravity_mps2: m (kg), g (m/s^2).
        inertia_body_kgm2, inertia_body_inv: (3, 3) I_b and I_b^-1.
        rotation: (3, 3) R; angular_velocity_radps: (3,) w, world frame.
        wrench: (6,) external wrench (N, N m about the COM), world frame.
        out: (6,) receives (dv/dt m/s^2, dw/dt rad/s^2), world frame.
    """
    w = angular_velocity_radps
    mom = mat3_vec(rotation, mat3_vec(inertia_body_kgm2, mat3_tvec(rotation, w)))
    tau = wrench[3:] - cross_one(w, mom)
    for i in range(3):
        out[i] = wrench[i] / mass_kg
    out[2] -= gravity_mps2
    out[3:] = mat3_vec(rotation, mat3_vec(inertia_body_inv, mat3_tvec(rotation, tau)))


#: prepare_qp's codes.
_READY, _NEW_GEOMETRY, _NO_CONTACT, _NON_FINITE = range(4)


@njit(cache=True)
def prepare_qp(
    mass_kg: float,
    gravity_mps2: float,
    inertia_body_kgm2: np.ndarray,
    inertia_body_inv: np.ndarray,
    position_m: np.ndarray,
    rotation: np.ndarray,
    angular_velocity_radps: np.ndarray,
    wrench: np.ndarray,
    qdd_des: np.ndarray,
    points_m: np.ndarray,
    active: np.ndarray,
    normals: np.ndarray,
    cached_active: np.ndarray,
    cached_points_m: np.ndarray,
    cached_normals: np.ndarray,
    maps: np.ndarray,
    triu_rows: np.ndarray,
    triu_cols: np.ndarray,
    reg: float,
    cost_scale: float,
    scale: np.ndarray,
    p_values: np.ndarray,
    lin: np.ndarray,
    free: np.ndarray,
) -> int:
    """One QP step's data in one call: :func:`free_acceleration` into ``free``, then, if the
    stance geometry is the cached one (:func:`same_active_geometry`), :func:`qp_data`.

    Returns:
        ``_NEW_GEOMETRY`` (the caller rebuilds the maps and calls again), ``_NO_CONTACT``,
        ``_NON_FINITE`` (q is not finite) or ``_READY``.
    """
    free_acceleration(
        mass_kg,
        gravity_mps2,
        inertia_body_kgm2,
        inertia_body_inv,
        rotation,
        angular_velocity_radps,
        wrench,
        free,
    )
    if not same_active_geometry(
        active, points_m, normals, cached_active, cached_points_m, cached_normals
    ):
        return _NEW_GEOMETRY
    if maps.shape[1] == 0:
        return _NO_CONTACT
    if not qp_data(
        inertia_body_inv,
        position_m,
        rotation,
        free,
        qdd_des,
        maps,
        triu_rows,
        triu_cols,
        reg,
        cost_scale,
        scale,
        p_values,
        lin,
    ):
        return _NON_FINITE
    return _READY


@njit(cache=True)
def qp_data(
    inertia_body_inv: np.ndarray,
    position_m: np.ndarray,
    rotation: np.ndarray,
    free: np.ndarray,
    qdd_des: np.ndarray,
    maps: np.ndarray,
    triu_rows: np.ndarray,
    triu_cols: np.ndarray,
    reg: float,
    cost_scale: float,
    scale: np.ndarray,
    p_values: np.ndarray,
    lin: np.ndarray,
) -> bool:
    """OSQP's P and q of the Jacobi-scaled problem (module docstring), written in place.

    Fills the per-step rows 3-5 of ``A = maps[:6]`` (the angular acceleration per unit
    edge weight, ``[-I_w^-1 [p]x, I_w^-1] [E; c x e]``: row r of -I_w^-1 [p]x is p x r),
    the Jacobi scales ``d_j = (|A_j|^2 + reg)^-1/2``, the upper triangle of
    ``P = k D (A^T A + reg I) D`` (diagonal exactly k) and ``q = k D A^T (c - qdd_des)``.

    Args:
        inertia_body_inv: (3, 3) I_b^-1.
        position_m, rotation: (3,) COM position p and (3, 3) R.
        free: (6,) free acceleration c.
        qdd_des: (6,) desired acceleration.
        maps: (12 + 3N, n) stacked maps (``ContactQp``); rows 3-5 are overwritten.
        triu_rows, triu_cols: (n (n + 1) / 2,) P's upper-triangle entries in CSC order.
        reg: w_l / w_a.
        cost_scale: k.
        scale: (n,) receives d.
        p_values: (n (n + 1) / 2 + 1,) receives P's entries (the last, the fixed
            variable's, is left alone).
        lin: (n + 1,) receives q (the last entry, the fixed variable's, is left alone).

    Returns:
        False if q is not finite: any NaN or inf input reaches q (a non-finite column of A
        makes its scale 0 and its scaled column NaN), and P's entries are cosines of
        scaled columns, bounded by 1 when q is finite.
    """
    inv_inertia = mat3_mul(mat3_mul(rotation, inertia_body_inv), rotation.T)
    n = maps.shape[1]
    for r in range(3):
        r0, r1, r2 = inv_inertia[r, 0], inv_inertia[r, 1], inv_inertia[r, 2]
        p0, p1, p2 = position_m[0], position_m[1], position_m[2]
        row = (p1 * r2 - p2 * r1, p2 * r0 - p0 * r2, p0 * r1 - p1 * r0, r0, r1, r2)
        for j in range(n):
            acc = 0.0
            for k in range(6):
                acc += row[k] * maps[6 + k, j]
            maps[3 + r, j] = acc
    scaled = np.empty((6, n))
    total = 0.0
    for j in range(n):
        norm_sq = reg
        for i in range(6):
            norm_sq += maps[i, j] * maps[i, j]
        scale[j] = norm_sq**-0.5
        acc = 0.0
        for i in range(6):
            scaled[i, j] = maps[i, j] * scale[j]
            acc += (free[i] - qdd_des[i]) * scaled[i, j]
        lin[j] = cost_scale * acc
        total += lin[j]
    for e in range(len(triu_rows)):
        i, j = triu_rows[e], triu_cols[e]
        if i == j:
            p_values[e] = cost_scale  # d_j^2 (|A_j|^2 + reg) = 1 exactly
        else:
            acc = 0.0
            for k in range(6):
                acc += scaled[k, i] * scaled[k, j]
            p_values[e] = cost_scale * acc
    return math.isfinite(total)


@njit(cache=True)
def contact_outputs(
    z: np.ndarray, scale: np.ndarray, maps: np.ndarray, free: np.ndarray, position_m: np.ndarray
) -> tuple[np.ndarray, bool]:
    """Acceleration, contact wrench and point forces of OSQP's solution z.

    The weights are ``lambda = d max(z, 0)`` (the last entry of z, the fixed variable,
    dropped): clipping to the bound z >= 0 makes any finite iterate feasible.

    Args:
        z: (n + 1,) OSQP's solution (scaled weights).
        scale: (n,) the Jacobi scales d.
        maps: (12 + 3N, n) stacked maps of ``ContactQp``.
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
    outputs[:6] += free
    force = outputs[6:9].copy()
    outputs[9:12] -= cross_one(position_m, force)
    finite = True
    for i in range(6):
        finite &= math.isfinite(outputs[i])
    return outputs, finite


@njit(cache=True)
def same_active_geometry(
    active: np.ndarray,
    points_m: np.ndarray,
    normals: np.ndarray,
    cached_active: np.ndarray,
    cached_points_m: np.ndarray,
    cached_normals: np.ndarray,
) -> bool:
    """Whether the active flags (N,) and the active points' positions and normals (N, 3)
    equal the cached ones exactly (inactive points are not compared)."""
    for i in range(len(active)):
        if active[i] != cached_active[i]:
            return False
        if active[i]:
            for k in range(3):
                if points_m[i, k] != cached_points_m[i, k] or normals[i, k] != cached_normals[i, k]:
                    return False
    return True


#: Factor on the Jacobi-scaled cost (P's diagonal becomes this, the minimiser is unchanged).
#: It lifts the Hessian's null-space eigenvalues (internal forces, held by the 1e-8
#: regulariser: w_l / w_a / |A_j|^2 ~ 2.5e-7 at factor 1) above OSQP's 1e-6 regularisation
#: of its linear systems, so that polishing resolves the split of the forces between the
#: points too: the benchmark's median point-force error drops from 3e-2 m g to 1e-6 m g at
#: 100. At 1000 the total-wrench error of the loose run grows (7e-3 m g).
_COST_SCALE = 100.0

#: OSQP's infinity; the extension API does not clamp np.inf as the wrapper does.
_OSQP_INFTY = osqp.constant("OSQP_INFTY")
#: OSQP's default initial rho (step size of its ADMM iteration).
_OSQP_DEFAULT_RHO = 0.1

_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


def _read_only(array: np.ndarray) -> np.ndarray:
    """A read-only float view: the compiled kernels see one array type (numba types a
    read-only array apart), whether the wrench is ``_ZERO6`` or a push's."""
    view = np.asarray(array, float).view()
    view.setflags(write=False)
    return view


#: OSQP statuses whose iterate is still a meaningful (if inaccurate) point to project.
_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_USABLE_ITERATE = (
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED,
)
#: OSQP's polish status OSQP_POLISH_SUCCESS (the C enum is not exported to Python).
_POLISH_SUCCESS = 1
