"""The compiled box-QP solver on the recorded corpus of real contact QPs, and on edge cases.

Tolerances (justified in the tests that use them):
* KKT: scaled gradient violation <= 1e-12 of |t - c| (the solver's own test), checked
  here with numpy from the unscaled problem;
* against scipy's BVLS: total wrench 1e-10 m g, point forces 1e-7 m g (looser: the
  internal forces are held by the 1e-8 regulariser alone);
* against OSQP's recorded answers: never a higher cost; total wrench within 1e-6 m g and
  point forces within 1e-2 m g wherever OSQP's answer passes the KKT check at 1e-8; the
  median wrench difference below 1e-9 m g. Where they differ more, OSQP's answer is not
  optimal (its cost is higher).
"""

from pathlib import Path

import numpy as np
import pytest
import scipy.optimize

from srb_env.npz_file import load_npz
from srb_env.sim.box_qp import BoxQp, BoxQpSettings, BoxQpStatus, solve_box_qp
from srb_env.sim.friction_geometry import friction_pyramid
from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState, bias_wrench, mass_matrix
from srb_env.terrain import SlopeTerrain
from tests.qp_oracles import contact_wrench_map

CORPUS_PATH = Path(__file__).parent / "data" / "contact_qp_corpus.npz"
SETTINGS = BoxQpSettings()
KKT_TOL = SETTINGS.kkt_tol
G = 9.80665


def load_corpus() -> dict[str, np.ndarray]:
    """The recorded corpus's arrays (tests/data/README.md)."""
    _, arrays = load_npz(CORPUS_PATH, "contact_qp_corpus", 1)
    return arrays


@pytest.fixture(scope="module")
def corpus():
    return load_corpus()


def problem_of(data: dict, i: int) -> BoxQp:
    n = int(data["n_var"][i])
    return BoxQp(
        np.ascontiguousarray(data["acc_map"][i][:, :n]),
        data["free_acc"][i],
        data["qdd_des"][i],
        data["upper"][i][:n],
        float(data["reg"][i]),
    )


def cold(problem: BoxQp):
    return solve_box_qp(problem, np.zeros(problem.acc_map.shape[1], np.int8), SETTINGS)


@pytest.fixture(scope="module")
def cold_results(corpus):
    return [cold(problem_of(corpus, i)) for i in range(len(corpus["n_var"]))]


def kkt_violation(problem: BoxQp, x: np.ndarray, bound_tol: float = 0.0) -> float:
    """Independent KKT check in the unscaled variables: per variable the gradient
    ``g = A^T (A x + c - t) + r x`` times the column scale ``(|A_j|^2 + r)^-1/2``: |g_j| if
    ``bound_tol < x_j < u_j - bound_tol``, max(-g_j, 0) at 0, max(g_j, 0) at u; the max,
    relative to |t - c|. Infinite if x leaves the box."""
    a, upper, reg = problem.acc_map, problem.upper, problem.reg
    if np.any(x < 0.0) or np.any(x > upper) or not np.all(np.isfinite(x)):
        return np.inf
    grad = a.T @ (a @ x + problem.free_acc - problem.target_acc) + reg * x
    grad /= np.sqrt(np.sum(a * a, axis=0) + reg)
    at_lower, at_upper = x <= bound_tol, upper - x <= bound_tol
    fixed = upper == 0.0
    violation = np.where(
        fixed,
        0.0,
        np.where(
            at_lower,
            np.maximum(-grad, 0.0),
            np.where(at_upper, np.maximum(grad, 0.0), np.abs(grad)),
        ),
    )
    return float(violation.max(initial=0.0) / np.linalg.norm(problem.target_acc - problem.free_acc))


def cost(problem: BoxQp, x: np.ndarray) -> float:
    resid = problem.acc_map @ x + problem.free_acc - problem.target_acc
    return float(resid @ resid + problem.reg * x @ x)


def wrench_of(data: dict, i: int, x: np.ndarray) -> np.ndarray:
    """Total contact wrench M A x (N, N m about the COM)."""
    rot = data["rotation"][i]
    mass = np.zeros((6, 6))
    mass[:3, :3] = data["mass_kg"][i] * np.eye(3)
    mass[3:, 3:] = rot @ data["inertia_body_kgm2"][i] @ rot.T
    return mass @ (problem_of(data, i).acc_map @ x)


def point_forces_of(data: dict, i: int, x: np.ndarray) -> np.ndarray:
    """(active points, 3) forces: each point's 4 edge weights times their unit edges."""
    n = int(data["n_var"][i])
    return (x[:, None] * data["edges"][i][:n]).reshape(-1, 4, 3).sum(axis=1)


def body_weight(data: dict, i: int) -> float:
    return float(data["mass_kg"][i] * data["gravity_mps2"][i])


def test_corpus_covers_the_cases_it_is_for(corpus):
    n_var, active = corpus["n_var"], corpus["active"]
    assert 300 <= len(n_var) <= 2000
    assert set(np.unique(n_var)) >= {8, 16}  # single and double stance
    switches = np.sum(
        (corpus["segment"][1:] == corpus["segment"][:-1])
        & np.any(active[1:] != active[:-1], axis=1)
    )
    assert switches >= 50
    assert np.sum(np.linalg.norm(corpus["external_wrench"][:, :3], axis=1) >= 999.0) >= 20
    assert np.sum(corpus["osqp_solves"] > 1) >= 100  # cold retry / refine / retry ran
    assert np.sum(~corpus["osqp_polished"]) >= 50  # ended in the tight ADMM retry


def test_kkt_conditions_hold_on_the_whole_corpus(corpus, cold_results):
    for i, res in enumerate(cold_results):
        problem = problem_of(corpus, i)
        assert res.status == BoxQpStatus.CONVERGED, (i, res)
        assert kkt_violation(problem, res.weights) <= KKT_TOL, i
        assert res.kkt_error <= KKT_TOL
        # The reported bound state is the one the weights have.
        free = res.bound_state == 0
        assert np.all(res.weights[res.bound_state == -1] == 0.0)
        assert np.all(res.weights[free] >= 0.0)


def test_the_kkt_check_rejects_points_that_are_not_the_minimiser(corpus, cold_results):
    # Without teeth the test above would prove nothing: nudging one free weight by 1e-3
    # of the largest (or clipping the unconstrained minimiser) must fail it.
    rejected = 0
    for i in range(0, len(cold_results), 7):
        res, problem = cold_results[i], problem_of(corpus, i)
        free = np.flatnonzero(res.bound_state == 0)
        if len(free) == 0:
            continue
        nudged = res.weights.copy()
        nudged[free[0]] += 1e-3 * res.weights.max()
        rejected += kkt_violation(problem, nudged) > KKT_TOL
        a = np.vstack([problem.acc_map, np.sqrt(problem.reg) * np.eye(len(nudged))])
        rhs = np.concatenate([problem.target_acc - problem.free_acc, np.zeros(len(nudged))])
        clipped = np.clip(np.linalg.lstsq(a, rhs, rcond=None)[0], 0.0, problem.upper)
        assert kkt_violation(problem, clipped) > KKT_TOL or np.allclose(clipped, res.weights)
    assert rejected >= 200


def test_agrees_with_scipy_bvls(corpus, cold_results):
    # An independent exact method (scipy's BVLS on the stacked least-squares form).
    for i in range(0, len(cold_results), 10):
        problem, res = problem_of(corpus, i), cold_results[i]
        n = len(res.weights)
        ref = scipy.optimize.lsq_linear(
            np.vstack([problem.acc_map, np.sqrt(problem.reg) * np.eye(n)]),
            np.concatenate([problem.target_acc - problem.free_acc, np.zeros(n)]),
            bounds=(0.0, problem.upper),
            method="bvls",
            tol=1e-13,
        )
        weight = body_weight(corpus, i)
        wrench_err = np.abs(wrench_of(corpus, i, res.weights - ref.x)).max()
        force_err = np.abs(point_forces_of(corpus, i, res.weights - ref.x)).max()
        assert wrench_err <= 1e-10 * weight, i
        assert force_err <= 1e-7 * weight, i


def test_agrees_with_osqp_where_osqp_is_optimal_and_is_never_worse(corpus, cold_results):
    wrench_errs = []
    osqp_optimal = 0
    for i, res in enumerate(cold_results):
        problem = problem_of(corpus, i)
        n = len(res.weights)
        osqp = corpus["osqp_weights"][i][:n]
        weight = body_weight(corpus, i)
        # The exact minimiser's cost is never above OSQP's (strict convexity: unique).
        assert cost(problem, res.weights) <= cost(problem, osqp) * (1 + 1e-12) + 1e-300, i
        wrench_err = np.abs(wrench_of(corpus, i, res.weights - osqp)).max() / weight
        wrench_errs.append(wrench_err)
        # OSQP's weights at a bound are ~eps_abs off it: 1e-6 of the largest counts as 0.
        if kkt_violation(problem, osqp, bound_tol=1e-6 * osqp.max(initial=0.0)) <= 1e-8:
            osqp_optimal += 1
            assert wrench_err <= 1e-6, i
            force_err = np.abs(point_forces_of(corpus, i, res.weights - osqp)).max()
            assert force_err <= 1e-2 * weight, i
        # The acceleration and wrench OSQP's path reported are those of its weights.
        np.testing.assert_allclose(
            problem.acc_map @ osqp + problem.free_acc, corpus["osqp_acceleration"][i], atol=1e-8
        )
    assert osqp_optimal >= 0.7 * len(cold_results)
    assert np.median(wrench_errs) <= 1e-9


def test_forces_stay_in_the_friction_cones(corpus, cold_results):
    for i, res in enumerate(cold_results):
        forces = point_forces_of(corpus, i, res.weights)
        normals = corpus["normals"][i][corpus["active"][i]]
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        f_n = np.sum(forces * normals, axis=1)
        f_t = np.linalg.norm(forces - f_n[:, None] * normals, axis=1)
        mu = corpus["friction_mu"][i]
        assert np.all(mu * f_n - f_t >= -1e-9 * body_weight(corpus, i)), i


BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
FEET = np.array([[0.12, 0.1, 0.0], [-0.12, 0.1, 0.0], [0.12, -0.1, 0.0], [-0.12, -0.1, 0.0]])


def standing_problem(feet: np.ndarray, normals: np.ndarray, mu: float) -> BoxQp:
    """The contact QP of a body at rest 0.9 m above the feet's middle, qdd_des = 0."""
    state = RigidBodyState(position_m=np.array([0.0, 0.0, 0.9 + feet[:, 2].mean()]))
    minv = np.linalg.inv(mass_matrix(BODY, state.rotation))
    grasp = contact_wrench_map(state.position_m, feet, friction_pyramid(normals, mu))
    free_acc = -minv @ bias_wrench(BODY, state)
    return BoxQp(minv @ grasp, free_acc, np.zeros(6), np.full(16, np.inf), 1e-8)


@pytest.mark.parametrize(("angle_deg", "mu"), [(0.0, 1.0), (20.0, 1.0), (25.0, 0.8)])
def test_standing_forces_carry_the_weight(angle_deg, mu):
    slope = SlopeTerrain(angle_deg=angle_deg, uphill_yaw_deg=30.0)
    feet = FEET.copy()
    feet[:, 2] = slope.height_m(feet[:, :2])
    normals = slope.normal(feet[:, :2])
    problem = standing_problem(feet, normals, mu)
    res = cold(problem)
    assert res.status == BoxQpStatus.CONVERGED
    forces = (res.weights[:, None] * friction_pyramid(normals, mu).reshape(-1, 3)).reshape(4, 4, 3)
    total = forces.sum(axis=(0, 1))
    # Zero acceleration is reachable (tan 25 deg < the pyramid's 0.59 at mu 0.8), so only the
    # 1e-8 regulariser keeps the residual from 0: r |lambda| / |A_j|^2 ~ 1e-6 of m g.
    np.testing.assert_allclose(total, [0.0, 0.0, BODY.mass_kg * G], atol=1e-5 * BODY.mass_kg * G)
    f_n = np.einsum("pkj,pj->p", forces, normals)
    assert np.all(f_n > 0)  # every point pushes: the regulariser spreads the load


def test_warm_start_gives_the_cold_answer_in_fewer_iterations(corpus, cold_results):
    warm_iters, cold_iters, last_state = [], [], {}
    for i, res in enumerate(cold_results):
        key = tuple(corpus["active"][i])
        if i == 0 or corpus["segment"][i] != corpus["segment"][i - 1]:
            last_state = {}
        if key in last_state:
            warm = solve_box_qp(problem_of(corpus, i), last_state[key], SETTINGS)
            assert warm.status == BoxQpStatus.CONVERGED
            scale = max(res.weights.max(initial=0.0), 1e-300)
            np.testing.assert_allclose(warm.weights, res.weights, rtol=0, atol=1e-9 * scale)
            np.testing.assert_array_equal(warm.bound_state, res.bound_state)
            warm_iters.append(warm.iterations)
            cold_iters.append(res.iterations)
        last_state[key] = res.bound_state
        # Started from its own answer's bound state, a solve is one factorisation.
        again = solve_box_qp(problem_of(corpus, i), res.bound_state, SETTINGS)
        assert again.iterations == 1
        np.testing.assert_allclose(again.weights, res.weights, rtol=1e-12, atol=1e-300)
    assert len(warm_iters) >= 1000
    assert np.mean(warm_iters) < 0.75 * np.mean(cold_iters)


@pytest.mark.parametrize("guess", [-1, 1, "random"])
def test_any_warm_guess_gives_the_same_minimiser(corpus, cold_results, guess):
    rng = np.random.default_rng(5)
    for i in range(0, len(cold_results), 11):
        n = int(corpus["n_var"][i])
        state = rng.integers(-1, 2, n) if guess == "random" else np.full(n, guess)
        res = solve_box_qp(problem_of(corpus, i), state.astype(np.int8), SETTINGS)
        ref = cold_results[i].weights
        assert res.status == BoxQpStatus.CONVERGED
        np.testing.assert_allclose(res.weights, ref, rtol=0, atol=1e-9 * max(ref.max(), 1e-300))


def random_problem(rng: np.random.Generator, n: int, bounded: float) -> BoxQp:
    """A random contact-like problem: angular rows ~10x the linear ones, a fraction of
    finite upper bounds (some of them zero)."""
    acc_map = rng.normal(size=(6, n)) * np.array([0.02] * 3 + [0.3] * 3)[:, None]
    upper = np.where(rng.random(n) < bounded, rng.exponential(100.0, n), np.inf)
    upper[rng.random(n) < 0.1] = 0.0
    return BoxQp(acc_map, rng.normal(size=6) * 5, rng.normal(size=6) * 10, upper, 1e-8)


def test_finite_upper_bounds_satisfy_kkt_and_match_bvls():
    # The corpus has no finite upper bounds (u = inf in the env): random problems do.
    rng = np.random.default_rng(11)
    at_upper = 0
    for _ in range(300):
        problem = random_problem(rng, int(rng.choice([4, 8, 12, 16])), bounded=0.5)
        res = cold(problem)
        assert res.status == BoxQpStatus.CONVERGED
        assert kkt_violation(problem, res.weights) <= KKT_TOL
        at_upper += np.sum(res.bound_state == 1)
        # scipy needs lb < ub: the fixed variables (u = 0) are left out of its problem.
        var = problem.upper > 0.0
        assert np.all(res.weights[~var] == 0.0)
        n = int(var.sum())
        ref = scipy.optimize.lsq_linear(
            np.vstack([problem.acc_map[:, var], np.sqrt(problem.reg) * np.eye(n)]),
            np.concatenate([problem.target_acc - problem.free_acc, np.zeros(n)]),
            bounds=(np.zeros(n), problem.upper[var]),
            method="bvls",
            tol=1e-13,
        )
        acc_err = np.abs(problem.acc_map[:, var] @ (res.weights[var] - ref.x)).max()
        assert acc_err <= 1e-9 * np.linalg.norm(problem.target_acc - problem.free_acc)
    assert at_upper >= 100


def test_no_variables_all_fixed_and_huge_targets():
    empty = BoxQp(np.zeros((6, 0)), np.ones(6), np.zeros(6), np.zeros(0), 1e-8)
    res = cold(empty)
    assert res.status == BoxQpStatus.CONVERGED
    assert res.weights.shape == (0,)
    rng = np.random.default_rng(2)
    fixed = random_problem(rng, 8, bounded=0.0)._replace(upper=np.zeros(8))
    res = cold(fixed)
    assert res.status == BoxQpStatus.CONVERGED
    assert np.all(res.weights == 0.0)
    # t = c: zero force is exact.
    same = random_problem(rng, 8, bounded=0.0)
    same = same._replace(target_acc=same.free_acc.copy())
    res = cold(same)
    assert res.status == BoxQpStatus.CONVERGED
    assert np.all(res.weights == 0.0)
    for magnitude in (1e6, 1e150):
        huge = random_problem(rng, 16, bounded=0.0)
        huge = huge._replace(target_acc=huge.target_acc * magnitude)
        res = cold(huge)
        assert res.status == BoxQpStatus.CONVERGED
        assert np.all(np.isfinite(res.weights))
        assert kkt_violation(huge, res.weights) <= KKT_TOL


@pytest.mark.parametrize(
    ("field", "value"),
    [("acc_map", np.nan), ("free_acc", np.inf), ("target_acc", -np.inf), ("target_acc", 1e308)],
)
def test_non_finite_data_give_zero_weights_and_a_flag(field, value):
    problem = random_problem(np.random.default_rng(3), 8, bounded=0.0)
    bad = getattr(problem, field).copy()
    bad.flat[1] = value
    if value == 1e308:
        bad[:] = value  # finite, but |t - c|^2 overflows
    res = cold(problem._replace(**{field: bad}))
    assert res.status == BoxQpStatus.NON_FINITE_INPUT
    assert np.all(res.weights == 0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [("reg", 0.0), ("reg", np.nan), ("upper", -1.0), ("upper", np.nan), ("upper", "short")],
)
def test_invalid_inputs_are_flagged_not_solved(field, value):
    problem = random_problem(np.random.default_rng(4), 8, bounded=0.0)
    if field == "reg":
        problem = problem._replace(reg=value)
    elif value == "short":
        problem = problem._replace(upper=np.full(7, np.inf))
    else:
        upper = problem.upper.copy()
        upper[2] = value
        problem = problem._replace(upper=upper)
    res = cold(problem)
    assert res.status == BoxQpStatus.INVALID_INPUT
    assert np.all(res.weights == 0.0)
    wrong_state = np.zeros(8, np.int8)
    wrong_state[0] = 2
    good = random_problem(np.random.default_rng(4), 8, bounded=0.0)
    assert solve_box_qp(good, wrong_state, SETTINGS).status == BoxQpStatus.INVALID_INPUT


def test_iteration_cap_returns_a_feasible_point_and_says_so(corpus, cold_results):
    capped = 0
    for i in range(0, len(cold_results), 5):
        if cold_results[i].iterations < 3:
            continue
        problem = problem_of(corpus, i)
        res = solve_box_qp(problem, np.zeros(len(problem.upper), np.int8), BoxQpSettings(1))
        assert res.status == BoxQpStatus.MAX_ITER
        assert res.iterations == 1
        assert np.all(np.isfinite(res.weights))
        assert np.all(res.weights >= 0.0)
        assert res.kkt_error > KKT_TOL
        capped += 1
    assert capped >= 50
