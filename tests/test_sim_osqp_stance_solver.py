"""OSQP stance driver: version check, a known optimum, the fallback statuses."""

import numpy as np
import osqp
import pytest
import scipy.optimize

from srb_env.sim.osqp_stance_solver import (
    AdmmSchedule,
    OsqpStanceSolver,
    SolveStatus,
    check_osqp_version,
    extension_solver,
)

SCHEDULE = AdmmSchedule(
    eps_abs=1e-2,
    eps_rel=1e-2,
    max_iter=1000,
    check_termination=5,
    polishing=True,
    scaling=0,
    refine_eps=1e-3,
    retry_eps=1e-6,
    rho=0.1,
)


def _box_qp(solver: OsqpStanceSolver, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Write a random strictly convex P and a q into the solver's buffers; returns both."""
    n = len(solver.lin) - 1
    rng = np.random.default_rng(seed)
    basis = rng.normal(size=(3, n))
    hessian = 100.0 * (basis.T @ basis + 0.1 * np.eye(n))
    solver.p_values[:-1] = hessian[solver.triu_rows, solver.triu_cols]
    solver.lin[:n] = 50.0 * rng.normal(size=n)
    return hessian, solver.lin[:n].copy()


def _box_optimum(hessian: np.ndarray, lin: np.ndarray) -> np.ndarray:
    """argmin 0.5 z^T P z + q^T z over z >= 0, by scipy's bounded quasi-Newton."""
    res = scipy.optimize.minimize(
        lambda z: (0.5 * z @ hessian @ z + lin @ z, hessian @ z + lin),
        np.zeros(len(lin)),
        jac=True,
        bounds=[(0.0, None)] * len(lin),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    return res.x


def test_installed_osqp_is_supported_and_other_majors_are_refused_by_name():
    check_osqp_version(osqp.__version__)
    for version in ("2.0.0", "0.6.7", "dev"):
        with pytest.raises(RuntimeError, match=rf"osqp {version} is installed.*osqp>=1\.0,<2"):
            check_osqp_version(version)


def test_extension_solver_refuses_an_osqp_object_that_was_not_set_up():
    with pytest.raises(RuntimeError, match=r"OSQP\._solver lacks"):
        extension_solver(osqp.OSQP())


@pytest.mark.parametrize("n_var", [4, 8, 16])
def test_solves_a_box_qp_to_its_optimum_warm_and_cold(n_var):
    solver = OsqpStanceSolver(n_var, SCHEDULE)
    hessian, lin = _box_qp(solver, seed=n_var)
    expected = _box_optimum(hessian, lin)
    for _ in range(3):  # cold, then warm started from its own solution
        result = solver.solve()
        assert result.status is SolveStatus.SOLVED
        assert result.message == "solved"
        np.testing.assert_allclose(result.z[:n_var], expected, atol=1e-6)
        assert result.z[n_var] == 0.0  # the variable fixed by l = u = 0
    solver.cold_start_next = True
    np.testing.assert_allclose(solver.solve().z[:n_var], expected, atol=1e-6)


def test_iteration_cap_reports_an_inaccurate_iterate_and_a_cold_next_start():
    schedule = AdmmSchedule(**{**SCHEDULE.__dict__, "max_iter": 1, "check_termination": 1})
    solver = OsqpStanceSolver(8, schedule)
    _box_qp(solver)
    result = solver.solve()
    assert result.status is SolveStatus.INACCURATE
    assert np.isfinite(result.z).all()
    assert solver.cold_start_next


def test_fallback_stages_follow_the_schedule():
    assert [sorted(s) for s in SCHEDULE.stage_settings()] == [
        ["eps_abs", "eps_rel"],
        ["eps_abs", "eps_rel", "polishing"],
    ]
    no_refine = AdmmSchedule(**{**SCHEDULE.__dict__, "refine_eps": None})
    assert no_refine.stage_settings() == [{"eps_abs": 1e-6, "eps_rel": 1e-6, "polishing": False}]
    unpolished = AdmmSchedule(**{**SCHEDULE.__dict__, "polishing": False})
    assert unpolished.stage_settings() == []


def test_no_variables_is_refused():
    with pytest.raises(ValueError, match="n_var"):
        OsqpStanceSolver(0, SCHEDULE)
