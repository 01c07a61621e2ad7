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

Two more exact rewrites improve OSQP's conditioning without changing the minimiser: the
cost is divided by w_a, and the variable is ``z = lambda / s`` with ``s = m g0`` (the body
weight at standard gravity), so that a standing body has z of order 1 instead of 100 N. In
OSQP form (``0.5 z^T P z + q^T z``, factor 2 dropped from both):

    P = s^2 (A^T A + (w_l / w_a) I),   q = s A^T (c - qdd_des)

The sparsity pattern (dense upper triangle of P, identity constraint matrix) is fixed:
inactive points keep their columns (zeroed) and get the upper bound ``u = 0``, so OSQP is
set up once and every step only calls ``update(Px=..., q=...)`` (and ``l``/``u`` when the
active set changes), warm started from the previous solution.

Because the only constraints are bounds, clipping any finite iterate to ``[0, u]`` gives a
feasible point: every returned force lies inside its pyramid, and the returned acceleration
is recomputed from the clipped weights, so it always satisfies the Newton-Euler equation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from srb_env.sim.rigid_body import (
    STANDARD_GRAVITY,
    RigidBodyParams,
    RigidBodyState,
    bias_wrench,
)
from srb_env.spatial import skew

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
    docs/simulation.md): at eps 1e-5 the contact-force error against a high-accuracy
    bounded least-squares reference is far below 1% of body weight, with a few tens of
    iterations; polishing was slower and is not needed at that accuracy.

    Attributes:
        friction_mu: friction coefficient mu (> 0); the pyramid edges make the angle
            atan(mu) with the normal (DESIGN: 1).
        max_contacts: number of contact points the QP is built for (2 feet x toe/heel).
        weight_acc: w_a, weight of ||qdd - qdd_des||^2 (DESIGN: 1e4).
        weight_lambda: w_l, weight of ||lambda||^2 in N^-2 (DESIGN: 1e-4).
        eps_abs, eps_rel: OSQP absolute/relative tolerances (scaled problem units).
        max_iter: OSQP iteration cap; past it the PROJECTED fallback is used.
        check_termination: OSQP checks convergence every this many iterations.
        polishing: OSQP solution polishing.
    """

    friction_mu: float = 1.0
    max_contacts: int = 4
    weight_acc: float = 1e4
    weight_lambda: float = 1e-4
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 1000
    check_termination: int = 5
    polishing: bool = False
    scaling: int = 10

    def __post_init__(self) -> None:
        if not (np.isfinite(self.friction_mu) and self.friction_mu > 0):
            raise ValueError(f"friction_mu must be finite and > 0, got {self.friction_mu}")
        if self.max_contacts < 1:
            raise ValueError(f"max_contacts must be >= 1, got {self.max_contacts}")
        for name in ("weight_acc", "weight_lambda", "eps_abs", "eps_rel"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("max_iter", "check_termination"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True)
class ContactSolution:
    """Result of one contact QP.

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


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (t1, t2), each (N, 3), with (t1, t2, n) right-handed orthonormal.

    t1 is world x projected onto the tangent plane (world y where n is close to x), so on
    flat ground the pyramid edges point along +-x and +-y.

    Args:
        normals: (N, 3) unit normals.
    """
    ref = np.zeros_like(normals)
    near_x = np.abs(normals[:, 0]) > 0.9
    ref[:, 0] = ~near_x
    ref[:, 1] = near_x
    t1 = ref - np.sum(ref * normals, axis=1, keepdims=True) * normals
    t1 /= np.sqrt(np.sum(t1 * t1, axis=1, keepdims=True))
    t2 = _cross_rows(normals, t1)
    return t1, t2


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
    n = normals[:, None, :]
    signs = np.array([1.0, -1.0])[None, :, None]
    edges = np.concatenate([n + mu * signs * t1[:, None, :], n + mu * signs * t2[:, None, :]], 1)
    return edges / np.sqrt(1.0 + mu * mu)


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


class ContactQp:
    """The contact QP for one SRB, set up once and re-solved every step.

    Per-step work is kept to a few small dense products (see docs/simulation.md for the
    profile): the pyramid edges ``E`` and the moments ``c_i x e_ik`` depend only on the
    active points and their normals, which are fixed for a whole stance, so they are
    cached and the torque rows are ``c_i x e_ik - p x e_ik``; OSQP is driven through its
    extension object to skip the Python wrapper's per-call bookkeeping.

    Args:
        params: the body's inertial parameters.
        settings: weights, friction and OSQP settings.
    """

    def __init__(self, params: RigidBodyParams, settings: ContactQpSettings | None = None):
        self.params = params
        self.settings = settings = settings or ContactQpSettings()
        n_pts = settings.max_contacts
        self._n_var = n_var = EDGES_PER_POINT * n_pts
        self._scale = params.mass_kg * STANDARD_GRAVITY  # z = lambda / s
        self._reg = settings.weight_lambda / settings.weight_acc
        # Upper-triangle entries in OSQP's CSC order (column by column, rows 0..j).
        self._triu_cols, self._triu_rows = np.nonzero(np.tril(np.ones((n_var, n_var))))
        self._lower = np.zeros(n_var)
        self._upper = np.zeros(n_var)
        # Cache of the stance geometry (see the class docstring), keyed on its inputs.
        self._geometry_key = b""
        self._edge_dirs = np.zeros((3, n_var))  # G[:3], inactive columns zero
        self._point_moments = np.zeros((3, n_var))  # c_i x e_ik, inactive columns zero
        self._amap = np.zeros((6, n_var))  # A = M^-1 G; rows 0-2 (E / m) set with the cache
        self._any_active = False
        # The initial P only fixes the (dense) pattern: every entry must be non-zero.
        p_init = sp.csc_matrix(np.triu(np.ones((n_var, n_var))) + n_var * np.eye(n_var))
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=p_init,
            q=np.zeros(n_var),
            A=sp.identity(n_var, format="csc"),
            l=self._lower,
            u=self._upper,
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
        # per call (measured 25 us of a 50 us solve here); the calls below are the same
        # update/solve API without that wrapper.
        self._ext = self._osqp._solver
        self._cold_start_next = True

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
        wrench = _ZERO6 if external_wrench is None else np.asarray(external_wrench, float)
        self._check_shapes(qdd_des, points_m, active, normals, wrench)

        params = self.params
        rot = state.rotation
        inv_inertia = rot @ params.inertia_body_inv @ rot.T  # I_w^-1
        # c = M^-1 (w_ext - b): the acceleration with zero contact force.
        free = wrench - bias_wrench(params, state)
        free[:3] /= params.mass_kg
        free[3:] = inv_inertia @ free[3:]

        self._update_geometry(points_m, active, normals)
        if not self._any_active:
            if not np.isfinite(free).all():
                self._raise_non_finite(state, qdd_des, points_m, normals, wrench)
            self._cold_start_next = True
            return self._result(
                _zeros(self._n_var), free, _zeros(6), QpOutcome.NO_CONTACT, "no_contact", 0
            )

        s = self._scale
        amap = self._amap
        # Torque rows (c_i - p) x e_ik = c_i x e_ik - p x e_ik, then times I_w^-1.
        torque_rows = self._point_moments - skew(state.position_m) @ self._edge_dirs
        amap[3:] = inv_inertia @ torque_rows
        hess = amap.T @ amap
        hess.flat[:: self._n_var + 1] += self._reg
        hess *= s * s
        lin = (s * (free - qdd_des)) @ amap
        # One test for NaN/inf anywhere in the data (any NaN or inf input reaches it).
        if not math.isfinite(hess.sum() + lin.sum()):
            self._raise_non_finite(state, qdd_des, points_m, normals, wrench)
            return self._ballistic(free, "non-finite QP data (overflow)")

        ext = self._ext
        # q before P: OSQP recomputes its data scaling (which includes q) when P changes.
        ext.update_data_vec(q=lin, l=None, u=None)
        ext.update_data_mat(
            P_x=hess[self._triu_rows, self._triu_cols], P_i=None, A_x=None, A_i=None
        )
        cold = self._cold_start_next
        if cold:
            self._cold_start()
        ext.solve()
        info = ext.info
        iterations = info.iter
        if info.status_val != _SOLVED and not cold:
            # A warm start far from this problem's optimum (after a stance switch or an
            # extreme step) can stall ADMM; one cold retry recovers those cases.
            self._cold_start()
            ext.solve()
            info = ext.info
            iterations += info.iter
        status_val = info.status_val
        z = ext.solution.x
        if status_val == _SOLVED:
            outcome = QpOutcome.SOLVED
        elif status_val in _USABLE_ITERATE and np.isfinite(z).all():
            outcome = QpOutcome.PROJECTED
            self._cold_start_next = True  # a poor iterate is a poor warm start
        else:
            return self._ballistic(free, info.status)
        weights = np.clip(z, self._lower, self._upper)
        weights *= s
        acc = amap @ weights
        acc += free
        if not math.isfinite(acc.sum()):
            return self._ballistic(free, info.status)
        contact = np.empty(6)  # G lambda
        contact[:3] = self._edge_dirs @ weights
        contact[3:] = torque_rows @ weights
        return self._result(weights, acc, contact, outcome, info.status, int(iterations))

    def _update_geometry(
        self, points_m: np.ndarray, active: np.ndarray, normals: np.ndarray
    ) -> None:
        """Recompute the cached edges and moments if the active points or normals changed."""
        key = active.tobytes() + points_m[active].tobytes() + normals[active].tobytes()
        if key == self._geometry_key:
            return
        self._geometry_key = key
        self._any_active = bool(active.any())
        self._upper[:] = np.where(np.repeat(active, EDGES_PER_POINT), _OSQP_INFTY, 0.0)
        self._ext.update_data_vec(q=None, l=self._lower, u=self._upper)
        unit = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        unit[~active] = (0.0, 0.0, 1.0)  # inactive normals may be anything, even zero
        edges = friction_pyramid(unit, self.settings.friction_mu)
        edges[~active] = 0.0  # inactive columns zero: their weights do not enter A
        flat = edges.reshape(-1, 3)
        self._edge_dirs[...] = flat.T
        self._amap[:3] = flat.T / self.params.mass_kg
        self._point_moments[...] = _cross_rows(np.repeat(points_m, EDGES_PER_POINT, 0), flat).T

    def _cold_start(self) -> None:
        """Start the next ADMM run from zero, with OSQP's initial rho.

        Restoring rho matters: after an extreme problem the adapted rho can stall the next
        ordinary solve for hundreds of iterations (found by the fallback tests).
        """
        self._ext.warm_start(_zeros(self._n_var), _zeros(self._n_var))
        self._ext.update_rho(_OSQP_DEFAULT_RHO)
        self._cold_start_next = False

    def _ballistic(self, free: np.ndarray, status: str) -> ContactSolution:
        self._cold_start_next = True
        return self._result(_zeros(self._n_var), free, _zeros(6), QpOutcome.BALLISTIC, status, 0)

    def _result(
        self,
        weights: np.ndarray,
        acc: np.ndarray,
        contact: np.ndarray,
        outcome: QpOutcome,
        status: str,
        iterations: int,
    ) -> ContactSolution:
        # f_i = V_i lambda_i (edges of inactive points are zero)
        forces = (self._edge_dirs * weights).reshape(3, -1, EDGES_PER_POINT).sum(2).T
        return ContactSolution(forces, acc, contact, outcome, status, iterations)

    def reset(self) -> None:
        """Forget the warm start (e.g. at an episode reset): the next solve starts cold."""
        self._cold_start_next = True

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


#: OSQP's infinity; the extension API does not clamp np.inf as the wrapper does.
_OSQP_INFTY = osqp.constant("OSQP_INFTY")
#: OSQP's default initial rho (step size of its ADMM iteration).
_OSQP_DEFAULT_RHO = 0.1

_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


def _zeros(n: int) -> np.ndarray:
    return np.zeros(n)


#: OSQP statuses whose iterate is still a meaningful (if inaccurate) point to project.
_SOLVED = osqp.SolverStatus.OSQP_SOLVED
_USABLE_ITERATE = (
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED,
)
