"""Contact-force QP of the SRB simulation: the orchestrator ``ContactQp``.

The problem (docs/simulation.md, "Contact QP"), for contact points c_i with friction
pyramids V_i (:mod:`srb_env.sim.friction_geometry`):

    min_{qdd, lambda}  w_a ||W^1/2 (qdd - qdd_des)||^2 + w_l ||lambda||^2
    s.t.               M qdd + b = J^T V lambda + w_ext,    lambda >= 0

(``W = diag(1, 1, 1, 1, 1, w_yaw)``, the identity in the supplement's cost; see
``ContactQpSettings.yaw_weight``)
with ``M``, ``b`` from :mod:`srb_env.sim.rigid_body` (world-frame Newton-Euler, gravity in
``b``), ``lambda`` (N) the weights of the 4 unit edges of each pyramid, and
``J^T = [I_3; [c_i - p]x]`` per point. ``M`` is invertible, so the equality fixes

    qdd = M^-1 (G lambda + w_ext - b) = A lambda + c,    G = J^T V,  A = M^-1 G

and substituting gives the *same* problem in ``lambda`` alone, a dense 4N-variable QP with
box constraints only:

    min_lambda ||W^1/2 (A lambda + c - qdd_des)||^2 + (w_l / w_a) ||lambda||^2,   0 <= lambda <= u

Only the ratio ``w_l / w_a`` (1e-8 by default) decides the minimiser. Two exact rewrites
keep it and make the problem easy for OSQP: the Jacobi-scaled variable
``z_j = lambda_j / d_j``, ``d_j = 1 / sqrt(|A_j|^2 + w_l / w_a)`` (a positive diagonal
scaling maps the box onto a box, and it replaces OSQP's own Ruiz equilibration, which
OSQP re-runs on every matrix update), and the cost times ``COST_SCALE / (2 w_a)``; the
compiled kernels (:mod:`srb_env.sim.contact_qp_kernels`) write the resulting P and q.

**Accuracy.** The Hessian's range has a condition number of about 1e4 (angular
accelerations per newton are ~10x the linear ones) and its 4N - 6 null-space directions
(internal forces) are held only by the 1e-8 regulariser, so ADMM alone converges slowly.
Instead, a loose ADMM run only identifies the active set and OSQP's polishing solves the
equality-constrained QP on that set, with refine and retry stages when polishing fails
(:mod:`srb_env.sim.osqp_stance_solver`).

Only the active points' edges are variables, with one OSQP instance per set of active
points, set up on its first use, updated in place and warm started from its own previous
solution. Because the only constraints are bounds, clipping any finite iterate to
``[0, u]`` gives a feasible point: every returned force lies inside its pyramid, and the
returned acceleration is recomputed from the clipped weights, so it always satisfies the
Newton-Euler equation.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from srb_env.sim import box_stance_solver
from srb_env.sim.box_qp import BoxQpSettings, BoxQpStatus
from srb_env.sim.box_stance_solver import (
    BoxContactSettings,
    BoxStanceCache,
    solve_box_contact,
)
from srb_env.sim.contact_qp_kernels import (
    NEW_GEOMETRY,
    NO_CONTACT,
    NON_FINITE,
    ContactProblem,
    CostScaling,
    StanceData,
    contact_outputs,
    prepare_qp,
)
from srb_env.sim.friction_geometry import EDGES_PER_POINT, stance_maps
from srb_env.sim.osqp_stance_solver import (
    AdmmSchedule,
    OsqpStanceSolver,
    SolveStatus,
    StanceSolve,
)
from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState, StateRecord

#: Factor on the Jacobi-scaled cost (P's diagonal becomes this, the minimiser is unchanged).
#: It lifts the Hessian's null-space eigenvalues (internal forces, held by the 1e-8
#: regulariser: w_l / w_a / |A_j|^2 ~ 2.5e-7 at factor 1) above OSQP's 1e-6 regularisation
#: of its linear systems, so that polishing resolves the split of the forces between the
#: points too: the benchmark's median point-force error drops from 3e-2 m g to 1e-6 m g at
#: 100. At 1000 the total-wrench error of the loose run grows (7e-3 m g).
COST_SCALE = 100.0

#: Values of ``ContactQpSettings.solver``: OSQP (the solver of record) or the exact
#: compiled box-QP solver (docs/box-qp.md).
QP_SOLVERS = ("osqp", "box")

_ZERO6 = np.zeros(6)
_ZERO6.setflags(write=False)


class QpOutcome(enum.Enum):
    """How the returned contact forces were obtained."""

    #: OSQP converged (status "solved"; weights clipped to the bounds, a ~eps_abs change),
    #: or the box solver met the KKT conditions (its exact minimiser).
    SOLVED = "solved"
    #: No active contact point: zero force is the exact solution; OSQP is not called.
    NO_CONTACT = "no_contact"
    #: Fallback. OSQP stopped early (max_iter, inaccurate): its finite iterate is projected
    #: onto the bounds, which is feasible, so forces stay in their cones; or the box
    #: solver stopped at a feasible point that is not the minimiser (max_iter, stalled).
    #: The next solve starts cold.
    PROJECTED = "projected"
    #: Fallback. No usable iterate (non-finite data or solution, solver error): zero contact
    #: force, i.e. a ballistic step. The next solve starts cold.
    BALLISTIC = "ballistic"


def check_force_limit(max_normal_force_n: float | None) -> None:
    """Refuse a bad ``max_normal_force_n`` (None, or finite and > 0).

    Raises:
        ValueError: the value (named).
    """
    if max_normal_force_n is None:
        return
    value = max_normal_force_n
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ValueError(f"max_normal_force_n must be None or a number > 0, got {value!r}")
    if not np.isfinite(value):
        raise ValueError(f"max_normal_force_n must be finite (None: no limit), got {value}")


def edge_limit_n(max_normal_force_n: float | None, friction_mu: float) -> float:
    """The cap on each pyramid edge's weight (N) that bounds a point's normal force by
    ``max_normal_force_n``: each of the 4 unit edges carries ``1 / sqrt(1 + mu^2)`` of
    its weight along the normal (inf: no limit)."""
    if max_normal_force_n is None:
        return math.inf
    return max_normal_force_n * math.sqrt(1.0 + friction_mu**2) / EDGES_PER_POINT


@dataclass(frozen=True)
class ContactQpSettings:
    """Problem weights, the solver and its settings.

    The solver settings are the ones measured by ``benchmarks/qp_step.py`` (see
    docs/simulation.md): a loose ADMM run plus polishing, with one tight retry when
    polishing fails, keeps the total contact-wrench error against a high-accuracy bounded
    least-squares reference below 1e-4 of body weight with a mean of about 11 iterations.

    Attributes:
        friction_mu: friction coefficient mu (> 0); the pyramid edges make the angle
            atan(mu) with the normal (default 1).
        max_contacts: number of contact points the QP is built for (2 feet x toe/heel).
        weight_acc: w_a, weight of ||qdd - qdd_des||^2 (default 1e4).
        weight_lambda: w_l, weight of ||lambda||^2 in N^-2 (default 1e-4).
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
        rho: OSQP's initial ADMM step size (osqp's documented default), also restored at
            every cold start.
        solver: "osqp" (the solver of record; the settings above) or "box" (the exact
            compiled solver of docs/box-qp.md with ``box_max_iter``; the OSQP settings are
            then unused).
        box_max_iter: the box solver's cap on factorisations per solve (corpus: at most
            21 needed).
        max_normal_force_n: the largest normal force a contact point can take (N), or
            None for none (the supplement's QP). A leg cannot press without bound: each
            pyramid edge's weight is capped at ``max_normal_force_n sqrt(1 + mu^2) / 4``,
            so that a point's normal force stays at most this (reached with no friction
            force). Both solvers (OSQP's bounds, on its scaled variables, are updated
            with each step's scales).
        yaw_weight: w_yaw, the weight of the yaw (world z angular) acceleration error
            relative to the other five components (default 1, the supplement's cost).
            Friction is what turns the body about the vertical and what holds it up
            against a tilt, and a spin costs no balance: below 1 the QP spends less of
            the friction cones on the spin of an off-centre shove and more on the tilt
            and the COM (docs/robustness.md, "Weighing the spin less").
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
    rho: float = 0.1
    solver: str = "osqp"
    box_max_iter: int = BoxQpSettings().max_iter
    max_normal_force_n: float | None = None
    yaw_weight: float = 1.0

    def __post_init__(self) -> None:  # noqa: C901 (independent checks, one per setting)
        if self.solver not in QP_SOLVERS:
            raise ValueError(f"solver {self.solver!r}: choose one of {QP_SOLVERS}")
        if not (np.isfinite(self.friction_mu) and self.friction_mu > 0):
            raise ValueError(f"friction_mu must be finite and > 0, got {self.friction_mu}")
        if self.max_contacts < 1:
            raise ValueError(f"max_contacts must be >= 1, got {self.max_contacts}")
        check_force_limit(self.max_normal_force_n)
        for name in ("weight_acc", "weight_lambda", "eps_abs", "eps_rel", "rho", "yaw_weight"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("refine_eps", "retry_eps"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be None or finite and > 0, got {value}")
        for name in ("max_iter", "check_termination", "box_max_iter"):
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
        status: OSQP's status string ("solved", "maximum iterations reached", ...), the
            box solver's status in lower case ("converged", "max_iter", "stalled", ...),
            or the outcome's name when no solver was called or it failed.
        iterations: OSQP's ADMM iterations or the box solver's factorisations (0 when
            not called).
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


class ContactQp:
    """The contact QP for one SRB, set up once per stance type and re-solved every step.

    Only the active points' edges are variables: one OSQP instance per set of active
    points (both feet, left, right, ...), each set up on first use and then only updated,
    so single stance solves a problem half the size (measured: OSQP's solve 11 instead of
    22 us). Each instance is warm started from its own previous solution.

    Per-step work is kept to two compiled calls around OSQP (see docs/simulation.md for
    the profile): the pyramid edges ``E`` and the moments ``c_i x e_ik`` about the world
    origin depend only on the active points and their normals, which are fixed for a whole
    stance, so they are cached in the stance's :class:`StanceData`, and the angular rows
    of ``A`` are one product ``[-I_w^-1 [p]x, I_w^-1] [E; c x e]`` per step.

    With ``settings.solver == "box"`` the same problem is solved exactly by the compiled
    box-QP path instead (:mod:`srb_env.sim.box_stance_solver`: one compiled call per
    step, its stance cache and one warm start per set of active points in
    :attr:`box_cache`).

    Args:
        params: the body's inertial parameters.
        settings: weights, friction, the solver and its settings.
    """

    def __init__(self, params: RigidBodyParams, settings: ContactQpSettings | None = None):
        self.params = params
        self.settings = settings = settings or ContactQpSettings()
        self._schedule = AdmmSchedule(
            eps_abs=settings.eps_abs,
            eps_rel=settings.eps_rel,
            max_iter=settings.max_iter,
            check_termination=settings.check_termination,
            polishing=settings.polishing,
            scaling=settings.scaling,
            refine_eps=settings.refine_eps,
            retry_eps=settings.retry_eps,
            rho=settings.rho,
        )
        self._solvers: dict[tuple[bool, ...], OsqpStanceSolver] = {}
        self._solver: OsqpStanceSolver | None = None  # None: no active point
        #: The driver's report of the last OSQP solve (None before the first), for
        #: diagnostics such as benchmarks/qp_stages.py.
        self.last_stance_solve: StanceSolve | None = None
        # The kernels' records, as the plain tuples they receive (contact_qp_kernels).
        self._body = tuple(params.record)
        n_pts = settings.max_contacts
        no_index = np.zeros(0, dtype=np.int64)
        # OSQP's buffers of a stance without active points (never written).
        self._no_buffers = {
            "triu_rows": no_index,
            "triu_cols": no_index,
            "p_values": np.zeros(1),
            "lin": np.zeros(1),
        }
        self._stance = StanceData(  # NaN points: never equal, the first call builds
            active=np.zeros(n_pts, dtype=bool),
            points_m=np.full((n_pts, 3), np.nan),
            normals=np.full((n_pts, 3), np.nan),
            maps=np.zeros((12 + 3 * n_pts, 0)),
            scale=np.zeros(0),
            **self._no_buffers,
        )
        self._stance_values = tuple(self._stance)
        self._free = np.zeros(6)
        #: The box path's state between steps (stance cache, warm starts), shared with
        #: the compiled policy step (srb_env.sim.policy_step) as its constants
        #: (``box_settings``) are.
        self.box_cache = BoxStanceCache.empty(n_pts)
        self._set_cost_and_bounds()

    def _set_cost_and_bounds(self) -> None:
        """The records that read the yaw weight and the normal-force cap: OSQP's cost
        scaling and the box path's constants (its per-stance OSQP solvers carry the cap:
        they are set up again where next used)."""
        settings = self.settings
        self._cost = tuple(
            CostScaling(
                reg=settings.weight_lambda / settings.weight_acc,
                cost_scale=COST_SCALE,
                yaw_scale=math.sqrt(settings.yaw_weight),
            )
        )
        self.box_settings = BoxContactSettings(
            settings.friction_mu,
            settings.weight_lambda / settings.weight_acc,
            BoxQpSettings(max_iter=settings.box_max_iter),
            edge_limit_n(settings.max_normal_force_n, settings.friction_mu),
            math.sqrt(settings.yaw_weight),
        )
        self._solvers.clear()
        self._solver = None
        self._stance = self._stance._replace(points_m=np.full_like(self._stance.points_m, np.nan))
        self._stance_values = tuple(self._stance)

    def set_limits(self, max_normal_force_n: float | None, yaw_weight: float) -> None:
        """Solve with another normal-force cap and yaw weight (``ContactQpSettings``'
        ``max_normal_force_n`` and ``yaw_weight``) from the next solve on: a controller's
        own during a transition. The next solves start cold.

        Raises:
            TypeError, ValueError: a bad cap or weight (named).
        """
        settings = replace(
            self.settings, max_normal_force_n=max_normal_force_n, yaw_weight=yaw_weight
        )
        if settings != self.settings:
            self.settings = settings
            self._set_cost_and_bounds()
            self.reset()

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
        active = np.asarray(active, dtype=bool)
        normals = np.asarray(normals, dtype=float)
        wrench = _ZERO6 if external_wrench is None else _read_only(external_wrench)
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
        # ContactProblem's fields in order, as the kernel takes it (a plain tuple: building
        # the NamedTuple costs more than this whole list of arguments).
        problem_values = (qdd_des, points_m, active, normals, wrench)
        if self.settings.solver == "box":
            return self._solve_box(state, ContactProblem(*problem_values))
        state_values = tuple(state.record)

        free = self._free
        code = prepare_qp(
            self._body, state_values, problem_values, self._cost, self._stance_values, free
        )
        if code == NEW_GEOMETRY:
            self._update_geometry(ContactProblem(*problem_values))
            code = prepare_qp(
                self._body, state_values, problem_values, self._cost, self._stance_values, free
            )
            if code == NEW_GEOMETRY:  # only a NaN compares unequal to itself
                code = NON_FINITE
        if code == NO_CONTACT:
            if not np.isfinite(free).all():
                raise_non_finite(state, ContactProblem(*problem_values))
            self.reset()  # after a flight the last solutions are stale warm starts
            return self._zero_force(free.copy(), QpOutcome.NO_CONTACT, "no_contact")
        if code == NON_FINITE:
            raise_non_finite(state, ContactProblem(*problem_values))
            return self._ballistic(free.copy(), "non-finite QP data (overflow)")

        stance = self._stance
        result = self.last_stance_solve = self._solver.solve(stance.scale)
        if result.status is SolveStatus.FAILED:
            return self._ballistic(free.copy(), result.message)
        outputs, finite = contact_outputs(
            result.z, stance.maps, stance.scale, free, state.position_m
        )
        if not finite:
            return self._ballistic(free.copy(), result.message)
        return ContactSolution(
            outputs[12:].reshape(-1, 3),
            outputs[:6],
            outputs[6:12],
            QpOutcome.SOLVED if result.status is SolveStatus.SOLVED else QpOutcome.PROJECTED,
            result.message,
            result.iterations,
        )

    def _solve_box(self, state: RigidBodyState, problem: ContactProblem) -> ContactSolution:
        """The box path's step (:func:`srb_env.sim.box_stance_solver.solve_box_contact`)."""
        outputs, outcome, status, iterations = solve_box_contact(
            self.params.record, state.record, problem, self.box_settings, self.box_cache
        )
        if outcome == box_stance_solver.BAD_INPUT:
            raise_non_finite(state, problem)
        return box_solution(outputs, outcome, status, iterations)

    def _update_geometry(self, problem: ContactProblem) -> None:
        """Switch solver and rebuild the stance data for new active points or normals."""
        active = problem.active.copy()
        mask = tuple(active.tolist())
        n_active = sum(mask)
        solver = None
        if n_active:
            solver = self._solvers.get(mask)
            if solver is None:
                solver = self._solvers[mask] = OsqpStanceSolver(
                    EDGES_PER_POINT * n_active, self._schedule, self.box_settings.edge_limit_n
                )
        self._solver = solver
        maps = stance_maps(
            problem.points_m,
            problem.normals,
            active,
            self.settings.friction_mu,
            self.params.mass_kg,
        )
        buffers = self._no_buffers
        if solver is not None:
            buffers = {
                "triu_rows": solver.triu_rows,
                "triu_cols": solver.triu_cols,
                "p_values": solver.p_values,
                "lin": solver.lin,
            }
        self._stance = StanceData(
            active=active,
            points_m=problem.points_m.copy(),
            normals=problem.normals.copy(),
            maps=maps,
            scale=np.empty(maps.shape[1]),
            **buffers,
        )
        self._stance_values = tuple(self._stance)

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
        self.box_cache.warm[:] = 0


def raise_non_finite(state: RigidBodyState | StateRecord, problem: ContactProblem) -> None:
    """Raise naming the first non-finite input of a QP step; return if all are finite (an
    overflow inside the QP data)."""
    named = [(name, getattr(problem, name)) for name in ContactProblem._fields]
    named += [(f"state.{name}", getattr(state, name)) for name in StateRecord._fields]
    for name, arr in named:
        if name != "active" and not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr}")


_BOX_OUTCOMES = {
    box_stance_solver.SOLVED: QpOutcome.SOLVED,
    box_stance_solver.NO_CONTACT: QpOutcome.NO_CONTACT,
    box_stance_solver.PROJECTED: QpOutcome.PROJECTED,
    box_stance_solver.BALLISTIC: QpOutcome.BALLISTIC,
}


def box_solution(
    outputs: np.ndarray, outcome: int, status: int, iterations: int
) -> ContactSolution:
    """The :class:`ContactSolution` of a box-path step's packed outputs and codes
    (:func:`srb_env.sim.box_stance_solver.solve_box_contact`)."""
    kind = _BOX_OUTCOMES[outcome]
    message = kind.value if status < 0 else BoxQpStatus(status).name.lower()
    return ContactSolution(
        outputs[12:].reshape(-1, 3), outputs[:6], outputs[6:12], kind, message, int(iterations)
    )


def _read_only(array: np.ndarray) -> np.ndarray:
    """A read-only float view: the compiled kernels see one array type (numba types a
    read-only array apart), whether the wrench is ``_ZERO6`` or a push's."""
    view = np.asarray(array, float).view()
    view.setflags(write=False)
    return view
