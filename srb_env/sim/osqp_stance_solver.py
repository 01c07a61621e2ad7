"""The OSQP driver of the contact QP: one solver instance per set of active points.

This is the one module of the project that talks to osqp. The problem it solves is the
Jacobi-scaled box-constrained QP of :mod:`srb_env.sim.contact_qp` (``0.5 z^T P z + q^T z``,
``0 <= z``), whose P and q the compiled kernels write into :attr:`OsqpStanceSolver.p_values`
and :attr:`OsqpStanceSolver.lin` in place; the sparsity pattern (dense upper triangle plus
one variable fixed to 0) and the bounds never change, so only P and q are updated.

**The solve schedule.** A loose ADMM run (``eps``, polished) identifies the active set and
OSQP's polishing solves the equality-constrained QP on it. If polishing fails (a wrong
active-set guess), ADMM goes on from its iterate through the fallback stages, in order:
``refine_eps`` with another polish, then the tight ``retry_eps`` without polishing; the
loop stops at the first stage that polishes successfully or stops converging. A run that
stops early leaves an iterate to project (``SolveStatus.INACCURATE``) and the next solve
starts cold (docs/simulation.md: how often each stage runs and matters).

**osqp API.** Set-up, warm starts and the rho reset use osqp's public ``OSQP`` API. The
per-solve calls (update of q and P, the solve, its info and solution, and the swap of the
stage settings, whose objects are built with the extension's ``OSQPSettings`` and
defaults as ``OSQP.setup`` builds its own) use the solver object of the osqp 1.x extension
that ``OSQP`` wraps, because the public calls cost more than the work they wrap on this
tiny problem (measured with 17 variables, CPU time per call: ``OSQP.solve`` 21 us against 12 us, as
it builds a namespace of every info field; ``OSQP.update(q=, Px=)`` 3.7 against 2.4 us;
``OSQP.update_settings`` 4.7 against 0.2 us; the QP runs 2-3 solves per policy step).
That handle is taken in one place, :func:`extension_solver`, behind a check of the osqp
version (pyproject bounds it to ``osqp>=1.0,<2``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

#: The osqp major version whose extension-level solver this module drives.
SUPPORTED_OSQP_MAJOR = 1
#: The extension solver's calls this module makes (all present in osqp 1.0-1.1).
_EXTENSION_CALLS = ("update_data_vec", "update_data_mat", "update_settings", "solve")
#: OSQPInfo.status_polish of a successful polish (osqp's C API documentation: successful
#: (1), unperformed (0), unsuccessful (-1)); osqp does not export the enum to Python.
POLISH_SUCCESS = 1
_SOLVED = osqp.SolverStatus.OSQP_SOLVED
#: OSQP statuses whose iterate is still a meaningful (if inaccurate) point to project.
_USABLE_ITERATE = (
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED,
)


@dataclass(frozen=True)
class AdmmSchedule:
    """OSQP settings of the solve schedule (module docstring).

    Attributes:
        eps_abs, eps_rel: tolerances of the first (loose) ADMM run.
        max_iter: iteration cap per run.
        check_termination: convergence is checked every this many iterations.
        polishing: polish after the first run (and after the refine stage).
        scaling: OSQP's Ruiz equilibration passes (0: the problem is scaled explicitly).
        refine_eps: tolerance (abs and rel) of the polished stage after a failed polish;
            None for no refine stage.
        retry_eps: tolerance of the unpolished stage after a failed (refine) polish;
            None for no retry stage.
        rho: OSQP's initial ADMM step size, set at set-up and restored at each cold start
            (after an extreme problem the adapted rho can stall the next ordinary solve
            for hundreds of iterations).
    """

    eps_abs: float
    eps_rel: float
    max_iter: int
    check_termination: int
    polishing: bool
    scaling: int
    refine_eps: float | None
    retry_eps: float | None
    rho: float

    def stage_settings(self) -> list[dict[str, float | bool]]:
        """The settings each fallback stage changes, in order (empty without polishing)."""
        stages: list[dict[str, float | bool]] = []
        if self.polishing and self.refine_eps is not None:
            stages.append({"eps_abs": self.refine_eps, "eps_rel": self.refine_eps})
        if self.polishing and self.retry_eps is not None:
            # ADMM at the tight tolerance is accurate by itself (benchmark: ~1e-4 m g);
            # polishing after it picked wrong active sets (4e-3 m g).
            stages.append(
                {"eps_abs": self.retry_eps, "eps_rel": self.retry_eps, "polishing": False}
            )
        return stages


class SolveStatus(enum.Enum):
    """What a :meth:`OsqpStanceSolver.solve` produced."""

    #: OSQP converged (status "solved").
    SOLVED = "solved"
    #: OSQP stopped early (iteration cap, inaccurate); its finite iterate is usable.
    INACCURATE = "inaccurate"
    #: No usable iterate (solver error, non-finite solution).
    FAILED = "failed"


class StanceSolve(NamedTuple):
    """Result of one stance solve.

    Attributes:
        z: (n + 1,) OSQP's solution (the last entry is the fixed variable); a view of the
            solver's buffer, valid until its next solve.
        status: see :class:`SolveStatus`.
        message: OSQP's status string ("solved", "maximum iterations reached", ...).
        iterations: ADMM iterations summed over the runs of the schedule.
        stages: fallback stages run after a failed polish (0, 1 refine, 2 refine + retry;
            1 is the retry alone without a refine stage).
    """

    z: np.ndarray
    status: SolveStatus
    message: str
    iterations: int
    stages: int


def check_osqp_version(version: str) -> None:
    """Raise if ``version`` (an osqp ``__version__``) is not the supported major version.

    Raises:
        RuntimeError: naming the installed version and the supported range.
    """
    major = version.split(".", 1)[0]
    if not major.isdigit() or int(major) != SUPPORTED_OSQP_MAJOR:
        raise RuntimeError(
            f"srb_env.sim.osqp_stance_solver drives the extension-level solver of osqp "
            f"{SUPPORTED_OSQP_MAJOR}.x, but osqp {version} is installed; install "
            f"'osqp>={SUPPORTED_OSQP_MAJOR}.0,<{SUPPORTED_OSQP_MAJOR + 1}' (the project's "
            "pyproject.toml requirement)"
        )


def extension_solver(solver: osqp.OSQP):
    """The osqp 1.x extension solver that a set-up ``OSQP`` wraps (module docstring).

    Raises:
        RuntimeError: for an osqp other than 1.x, or one whose wrapper no longer holds
            an extension solver with the calls this module makes.
    """
    check_osqp_version(osqp.__version__)
    handle = getattr(solver, "_solver", None)
    missing = [name for name in _EXTENSION_CALLS if not hasattr(handle, name)]
    if handle is None or missing:
        raise RuntimeError(
            f"osqp {osqp.__version__}: OSQP._solver lacks {missing or 'everything'}; "
            "srb_env.sim.osqp_stance_solver was written against osqp 1.0-1.1"
        )
    return handle


class OsqpStanceSolver:
    """An OSQP instance set up once for one set of active points, re-solved per step.

    Its variables are the z of the active points' edges (``n_var``) plus one variable fixed
    to 0 by ``l = u = 0``: OSQP skips polishing when no bound is active (double stance
    with every weight positive), so this keeps an active row in every problem.

    Args:
        n_var: number of edge weights (4 x the active points), >= 1.
        schedule: the OSQP settings.
        edge_limit_n: the upper bound of every edge weight lambda (N; inf: none), put on
            z = lambda / d with each solve's scales d.
    """

    def __init__(self, n_var: int, schedule: AdmmSchedule, edge_limit_n: float = math.inf):
        if n_var < 1:
            raise ValueError(f"n_var must be >= 1, got {n_var}")
        # Upper-triangle entries (row, column) of the (n_var, n_var) Hessian in OSQP's
        # CSC order (column by column, rows 0..j).
        cols, rows = np.nonzero(np.tril(np.ones((n_var, n_var))))
        #: (n_var (n_var + 1) / 2,) row and column of each P entry the kernels write.
        self.triu_rows = np.ascontiguousarray(rows)
        self.triu_cols = np.ascontiguousarray(cols)
        #: P's entries, written by the kernels; the last (the fixed variable's) stays 1.
        self.p_values = np.ones(len(rows) + 1)
        #: q, written by the kernels; the last entry (the fixed variable's) stays 0.
        self.lin = np.zeros(n_var + 1)
        upper = np.full(n_var + 1, np.inf)
        upper[n_var] = 0.0
        self._upper = upper  # with a finite edge_limit_n, rewritten before each solve
        self._edge_limit_n = edge_limit_n
        # The initial P only fixes the pattern: every entry must be non-zero.
        p_init = np.eye(n_var + 1)
        p_init[:n_var, :n_var] += np.triu(np.ones((n_var, n_var))) + n_var * np.eye(n_var)
        loose = {
            "eps_abs": schedule.eps_abs,
            "eps_rel": schedule.eps_rel,
            "max_iter": schedule.max_iter,
            "check_termination": schedule.check_termination,
            "polishing": schedule.polishing,
            "scaling": schedule.scaling,
            "rho": schedule.rho,
            "warm_starting": True,
            "verbose": False,
        }
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            P=sp.csc_matrix(p_init),
            q=self.lin,
            A=sp.identity(n_var + 1, format="csc"),
            l=np.zeros(n_var + 1),
            u=upper,
            **loose,
        )
        self._rho = schedule.rho
        self._zero = np.zeros(n_var + 1)
        self._ext = extension_solver(self._osqp)
        # Complete settings objects of the loose run and of each stage, swapped in by the
        # extension's update_settings (settings OSQP cannot change after set-up, such as
        # scaling, are ignored there).
        self._loose = self._settings_object(loose)
        self._stages = tuple(
            self._settings_object({**loose, **stage}) for stage in schedule.stage_settings()
        )
        self.cold_start_next = True

    def _settings_object(self, values: dict[str, float | bool]):
        """An OSQP settings object: osqp's defaults with ``values`` set (as in set-up)."""
        settings = type(self._osqp.settings)()
        self._osqp.ext.osqp_set_default_settings(settings)
        for name, value in values.items():
            setattr(settings, name, value)
        return settings

    def cold_start(self) -> None:
        """Start the next ADMM run from zero, with the initial rho."""
        self._osqp.warm_start(x=self._zero, y=self._zero)
        self._osqp.update_settings(rho=self._rho)
        self.cold_start_next = False

    def solve(self, scale: np.ndarray | None = None) -> StanceSolve:
        """Solve with the current :attr:`p_values` and :attr:`lin` (module docstring).

        Args:
            scale: (n_var,) the Jacobi scales d of this step's variables, which turn the
                edge bound into bounds on z; needed with a finite ``edge_limit_n`` only.

        Raises:
            ValueError: a finite ``edge_limit_n`` and no ``scale``.
        """
        ext = self._ext
        upper = None
        if self._edge_limit_n < math.inf:
            if scale is None:
                raise ValueError("a bounded stance solve needs the variables' scales")
            upper = self._upper
            np.divide(self._edge_limit_n, scale, out=upper[: len(scale)])
        ext.update_data_vec(self.lin, None, upper)  # positional: cheaper for pybind
        ext.update_data_mat(self.p_values, None, None, None)
        if self.cold_start_next:
            self.cold_start()
        ext.solve()
        info = ext.info
        status, polished, iterations = info.status_val, info.status_polish, info.iter
        stages = 0
        if status == _SOLVED and polished != POLISH_SUCCESS and self._stages:
            # The loose iterate is not accurate enough: ADMM goes on from it.
            for stage in self._stages:
                ext.update_settings(stage)
                ext.solve()
                info = ext.info
                status, polished = info.status_val, info.status_polish
                iterations += info.iter
                stages += 1
                if status != _SOLVED or polished == POLISH_SUCCESS:
                    break
            ext.update_settings(self._loose)
        z = ext.solution.x
        if status == _SOLVED:
            outcome = SolveStatus.SOLVED
        elif status in _USABLE_ITERATE and np.isfinite(z).all():
            outcome = SolveStatus.INACCURATE
            self.cold_start_next = True  # a poor iterate is a poor warm start
        else:
            outcome = SolveStatus.FAILED
            self.cold_start_next = True
        return StanceSolve(z, outcome, info.status, int(iterations), stages)
