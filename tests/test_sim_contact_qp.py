"""Contact QP: static balance, friction cones, slopes, fallbacks, reference optimum."""

import numpy as np
import pytest

from srb_env.sim.contact_qp import ContactQp, ContactQpSettings, QpOutcome
from srb_env.sim.friction_geometry import friction_pyramid
from srb_env.sim.rigid_body import (
    STANDARD_GRAVITY,
    RigidBodyParams,
    RigidBodyState,
    bias_wrench,
    mass_matrix,
)
from srb_env.spatial import so3_exp
from srb_env.terrain import SlopeTerrain
from tests.qp_oracles import bvls_reference

G = STANDARD_GRAVITY
BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
FEET = np.array([[0.12, 0.1, 0.0], [-0.12, 0.1, 0.0], [0.12, -0.1, 0.0], [-0.12, -0.1, 0.0]])
UP = np.tile([0.0, 0.0, 1.0], (4, 1))
ALL = np.ones(4, dtype=bool)
SOLVERS = ("osqp", "box")


def _standing(height=0.9):
    return RigidBodyState(position_m=np.array([0.0, 0.0, height]))


def _cone_slack(forces, normals, mu):
    """mu f_n - |f_t| per point (>= 0 inside the cone) and f_n."""
    f_n = np.sum(forces * normals, axis=1)
    f_t = np.linalg.norm(forces - f_n[:, None] * normals, axis=1)
    return mu * f_n - f_t, f_n


@pytest.mark.parametrize("solver", SOLVERS)
def test_double_stance_at_rest_carries_the_weight_inside_the_cones(solver):
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    sol = qp.solve(_standing(), np.zeros(6), FEET, ALL, UP)
    assert sol.outcome is QpOutcome.SOLVED
    assert not sol.fallback
    total = sol.forces_n.sum(0)
    assert total[2] == pytest.approx(BODY.mass_kg * G, rel=0.01)
    assert np.abs(total[:2]).max() < 0.01 * BODY.mass_kg * G
    slack, f_n = _cone_slack(sol.forces_n, UP, 1.0)
    assert np.all(slack >= -1e-9)
    assert np.all(f_n >= -1e-9)
    np.testing.assert_allclose(sol.acceleration, 0.0, atol=0.05)
    # The reported wrench is consistent with the reported acceleration: M qdd + b = G lambda.
    state = _standing()
    np.testing.assert_allclose(
        mass_matrix(BODY, state.rotation) @ sol.acceleration + bias_wrench(BODY, state),
        sol.contact_wrench,
        atol=1e-9,
    )


def test_pyramid_edges_lie_on_the_cone_about_any_normal():
    rng = np.random.default_rng(3)
    normals = rng.normal(size=(50, 3))
    normals[:, 2] = np.abs(normals[:, 2]) + 0.2
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    for mu in (0.5, 1.0):
        edges = friction_pyramid(normals, mu)
        np.testing.assert_allclose(np.linalg.norm(edges, axis=2), 1.0, atol=1e-12)
        cos = np.einsum("nkj,nj->nk", edges, normals)
        np.testing.assert_allclose(cos, 1.0 / np.sqrt(1.0 + mu * mu), atol=1e-12)


# The inscribed pyramid holds a tangential load of mu / (|cos a| + |sin a|) times the
# normal one at angle a to its edges: 0.8 / 1.37 = 0.59 > tan 25 deg here.
@pytest.mark.parametrize(("angle_deg", "mu"), [(20.0, 1.0), (25.0, 0.8)])
@pytest.mark.parametrize("solver", SOLVERS)
def test_standing_on_a_slope_keeps_forces_in_the_slope_normal_cones(angle_deg, mu, solver):
    slope = SlopeTerrain(angle_deg=angle_deg, uphill_yaw_deg=30.0)
    feet = FEET.copy()
    feet[:, 2] = slope.height_m(feet[:, :2])
    normals = slope.normal(feet[:, :2])
    qp = ContactQp(BODY, ContactQpSettings(friction_mu=mu, solver=solver))
    sol = qp.solve(_standing(1.0), np.zeros(6), feet, ALL, normals)
    assert sol.outcome is QpOutcome.SOLVED
    slack, f_n = _cone_slack(sol.forces_n, normals, mu)
    assert np.all(slack >= -1e-9)
    assert np.all(f_n > 0)
    # tan(angle) < mu: friction holds the body still, so the forces carry its weight.
    np.testing.assert_allclose(
        sol.forces_n.sum(0), [0.0, 0.0, BODY.mass_kg * G], atol=0.01 * BODY.mass_kg * G
    )


@pytest.mark.parametrize("solver", SOLVERS)
def test_too_steep_for_friction_the_body_slides_and_forces_stay_in_the_cone(solver):
    slope = SlopeTerrain(angle_deg=50.0)  # tan 50 deg = 1.19 > mu = 0.5
    feet = FEET.copy()
    feet[:, 2] = slope.height_m(feet[:, :2])
    normals = slope.normal(feet[:, :2])
    qp = ContactQp(BODY, ContactQpSettings(friction_mu=0.5, solver=solver))
    sol = qp.solve(_standing(1.0), np.zeros(6), feet, ALL, normals)
    slack, _ = _cone_slack(sol.forces_n, normals, 0.5)
    assert np.all(slack >= -1e-9)
    # The weight cannot be carried: the body accelerates, with a downhill (-x) component.
    assert np.linalg.norm(sol.acceleration[:3]) > 1.0
    assert sol.acceleration[0] < 0


@pytest.mark.parametrize("solver", SOLVERS)
def test_inactive_points_carry_no_force_and_the_active_set_can_change(solver):
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    state = _standing()
    # Each diagonal pair (left toe + right heel, ...) has the COM above its support line,
    # so the weight can be carried with zero acceleration.
    diagonal = np.array([True, False, False, True])
    for mask in (ALL, diagonal, ALL, ~diagonal, ALL):
        sol = qp.solve(state, np.zeros(6), FEET, mask, UP)
        assert sol.outcome is QpOutcome.SOLVED
        np.testing.assert_array_equal(sol.forces_n[~mask], 0.0)
        assert sol.forces_n.sum(0)[2] == pytest.approx(BODY.mass_kg * G, rel=0.01)
    # One foot alone, with the COM beside it, cannot stay at rest: the QP returns the
    # closest achievable acceleration (a fall towards the unsupported side, +y -> -y).
    one_foot = np.array([True, True, False, False])
    sol = qp.solve(state, np.zeros(6), FEET, one_foot, UP)
    assert sol.outcome is QpOutcome.SOLVED
    assert np.abs(sol.acceleration).max() > 0.1


@pytest.mark.parametrize("solver", SOLVERS)
def test_solution_matches_a_high_accuracy_bounded_least_squares_reference(solver):
    rng = np.random.default_rng(7)
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    for _ in range(20):
        state = RigidBodyState(
            position_m=np.array([0.0, 0.0, 0.9]) + 0.1 * rng.normal(size=3),
            rotation=so3_exp(0.3 * rng.normal(size=3)),
            linear_velocity_mps=rng.normal(size=3),
            angular_velocity_radps=rng.normal(size=3),
        )
        qdd_des = rng.normal(size=6) * [3, 3, 3, 10, 10, 10]
        sol = qp.solve(state, qdd_des, FEET, ALL, UP)
        # Same problem in the original variables, solved by scipy's BVLS to 1e-12.
        _, ref_wrench, ref_acceleration = bvls_reference(BODY, state, qdd_des, FEET, ALL, UP)
        assert sol.outcome is QpOutcome.SOLVED
        # The physically relevant output, the total wrench and hence the acceleration,
        # is pinned down; single point forces may differ along the null space of G,
        # where only the 1e-8-relative lambda regulariser decides.
        np.testing.assert_allclose(sol.contact_wrench, ref_wrench, atol=0.01 * BODY.mass_kg * G)
        # eps 1e-5 in the scaled problem: ~1% of these (large, random) accelerations.
        np.testing.assert_allclose(sol.acceleration, ref_acceleration, atol=0.1)


@pytest.mark.parametrize("solver", SOLVERS)
def test_yaw_weight_matches_the_weighted_reference_and_trades_spin_for_tilt(solver):
    """With ``yaw_weight`` w the QP is the weighted least squares of the BVLS reference;
    when the friction cones cannot meet a spin demand and the rest (an off-centre
    shove), a smaller w leaves more of the spin and less of the rest unmet."""
    rng = np.random.default_rng(11)
    weighted = ContactQp(BODY, ContactQpSettings(solver=solver, yaw_weight=0.2))
    for _ in range(10):
        state = RigidBodyState(
            position_m=np.array([0.0, 0.0, 0.9]) + 0.1 * rng.normal(size=3),
            rotation=so3_exp(0.3 * rng.normal(size=3)),
            angular_velocity_radps=rng.normal(size=3),
        )
        qdd_des = rng.normal(size=6) * [3, 3, 3, 10, 10, 10]
        sol = weighted.solve(state, qdd_des, FEET, ALL, UP)
        _, ref_wrench, _ = bvls_reference(
            BODY, state, qdd_des, FEET, ALL, UP, ContactQpSettings(yaw_weight=0.2)
        )
        assert sol.outcome is QpOutcome.SOLVED
        np.testing.assert_allclose(sol.contact_wrench, ref_wrench, atol=0.01 * BODY.mass_kg * G)
    # One heel-toe pair under the COM, asked to hold the body and to brake a pitch and a
    # fast spin at once: more than its cones can give. In a weighted least squares a
    # smaller weight on one residual can only leave more of it and less of the rest.
    one_foot = np.array([True, True, False, False])
    state = RigidBodyState(position_m=np.array([0.0, 0.1, 0.9]))
    qdd_des = np.array([0.0, 0.0, 0.0, 0.0, -40.0, -150.0])
    unmet = {}
    for w in (1.0, 0.2):
        qp = ContactQp(BODY, ContactQpSettings(solver=solver, yaw_weight=w))
        error = qp.solve(state, qdd_des, FEET, one_foot, UP).acceleration - qdd_des
        unmet[w] = (np.linalg.norm(error[:5]), abs(error[5]))
    assert unmet[0.2][0] < 0.97 * unmet[1.0][0], unmet  # the COM and the tilt: better met
    assert unmet[0.2][1] > 2 * unmet[1.0][1], unmet  # the spin: less met


@pytest.mark.parametrize("solver", SOLVERS)
def test_no_active_contact_is_ballistic_without_calling_the_solver(solver):
    sol = ContactQp(BODY, ContactQpSettings(solver=solver)).solve(
        _standing(), np.ones(6), FEET, np.zeros(4, bool), UP
    )
    assert sol.outcome is QpOutcome.NO_CONTACT
    assert sol.iterations == 0
    assert not sol.fallback
    np.testing.assert_array_equal(sol.forces_n, 0.0)
    np.testing.assert_allclose(sol.acceleration, [0, 0, -G, 0, 0, 0])


# At 1e306 numpy warns of the overflow that triggers the fallback; that is expected.
@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("scale", [1e6, 1e200, 1e306])
@pytest.mark.parametrize("solver", SOLVERS)
def test_huge_desired_acceleration_never_yields_nan(scale, solver):
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    sol = qp.solve(_standing(), scale * np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0]), FEET, ALL, UP)
    assert np.isfinite(sol.forces_n).all()
    assert np.isfinite(sol.acceleration).all()
    slack, _ = _cone_slack(sol.forces_n, UP, 1.0)
    assert np.all(slack >= -1e-6 * max(1.0, np.abs(sol.forces_n).max()))
    if scale > 1e300:  # the QP data overflow: the reported zero-force fallback
        assert sol.outcome is QpOutcome.BALLISTIC
        assert sol.fallback
        np.testing.assert_array_equal(sol.forces_n, 0.0)
    # The solver recovers on the next ordinary step.
    after = qp.solve(_standing(), np.zeros(6), FEET, ALL, UP)
    assert after.outcome is QpOutcome.SOLVED
    assert after.forces_n.sum(0)[2] == pytest.approx(BODY.mass_kg * G, rel=0.01)


def test_iteration_cap_gives_the_projected_fallback_inside_the_cones():
    qp = ContactQp(BODY, ContactQpSettings(max_iter=1, check_termination=1))
    sol = qp.solve(_standing(), np.array([5.0, 0, 30.0, 0, 20.0, 0]), FEET, ALL, UP)
    assert sol.outcome is QpOutcome.PROJECTED
    assert sol.fallback
    assert np.isfinite(sol.forces_n).all()
    slack, f_n = _cone_slack(sol.forces_n, UP, 1.0)
    assert np.all(slack >= -1e-9)
    assert np.all(f_n >= 0)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("solver", SOLVERS)
def test_non_finite_or_misshapen_inputs_raise_naming_them(solver):
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    bad = FEET.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="points_m"):
        qp.solve(_standing(), np.zeros(6), bad, ALL, UP)
    with pytest.raises(ValueError, match="qdd_des"):
        qp.solve(_standing(), np.full(6, np.inf), FEET, ALL, UP)
    with pytest.raises(ValueError, match="shapes"):
        qp.solve(_standing(), np.zeros(5), FEET, ALL, UP)
    with pytest.raises(ValueError, match="friction_mu"):
        ContactQpSettings(friction_mu=0.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_repeated_runs_are_bit_identical(solver):
    def run():
        qp, rng, out = (
            ContactQp(BODY, ContactQpSettings(solver=solver)),
            np.random.default_rng(0),
            [],
        )
        for k in range(50):
            mask = ALL if k % 10 < 7 else np.array([True, True, False, False])
            sol = qp.solve(_standing(), rng.normal(size=6), FEET, mask, UP)
            out.append(np.concatenate([sol.forces_n.ravel(), sol.acceleration, [sol.iterations]]))
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


def test_default_settings_meet_the_stated_accuracy_in_wrench_and_point_forces():
    # docs/simulation.md: total wrench within 1e-3 m g; polished steps also resolve the
    # split between the points (the null space of G, decided by the 1e-8 regulariser).
    rng = np.random.default_rng(11)
    qp = ContactQp(BODY)
    weight = BODY.mass_kg * G
    point_errors = []
    for k in range(30):
        state = RigidBodyState(
            position_m=np.array([0.0, 0.0, 0.9]) + 0.03 * rng.normal(size=3),
            rotation=so3_exp(0.1 * rng.normal(size=3)),
            linear_velocity_mps=0.2 * rng.normal(size=3),
            angular_velocity_radps=0.5 * rng.normal(size=3),
        )
        mask = ALL if k % 3 else np.array([True, True, False, False])
        qdd_des = rng.normal(size=6) * [1, 1, 1, 3, 3, 3]
        sol = qp.solve(state, qdd_des, FEET, mask, UP)
        assert sol.outcome is QpOutcome.SOLVED
        ref_forces, ref_wrench, _ = bvls_reference(BODY, state, qdd_des, FEET, mask, UP)
        np.testing.assert_allclose(sol.contact_wrench, ref_wrench, atol=1e-3 * weight)
        point_errors.append(np.abs(sol.forces_n - ref_forces).max() / weight)
    assert np.median(point_errors) < 1e-4


def test_identical_problem_repeated_stays_solved_through_the_tight_retry():
    # Warm started at its own optimum, polishing cannot reduce the residuals, so OSQP
    # reports it failed; the tight ADMM retry must then return the same solution.
    qp = ContactQp(BODY)
    state = RigidBodyState(position_m=np.array([0.02, 0.01, 0.9]))
    qdd_des = np.array([0.5, 0.0, 1.0, 0.3, 0.0, 0.2])
    first = qp.solve(state, qdd_des, FEET, ALL, UP)
    for _ in range(3):
        again = qp.solve(state, qdd_des, FEET, ALL, UP)
        assert again.outcome is QpOutcome.SOLVED
        np.testing.assert_allclose(
            again.contact_wrench, first.contact_wrench, atol=1e-4 * BODY.mass_kg * G
        )


def test_retry_eps_is_validated_and_can_be_disabled():
    with pytest.raises(ValueError, match="retry_eps"):
        ContactQpSettings(retry_eps=0.0)
    qp = ContactQp(BODY, ContactQpSettings(retry_eps=None))
    sol = qp.solve(_standing(), np.zeros(6), FEET, ALL, UP)
    assert sol.outcome is QpOutcome.SOLVED
    assert sol.forces_n.sum(0)[2] == pytest.approx(BODY.mass_kg * G, rel=0.01)


@pytest.mark.parametrize("solver", SOLVERS)
def test_stance_switches_and_flights_match_fresh_solves(solver):
    # One OSQP instance per set of active points, warm started from its own last solve
    # (cold after a flight): the answers must not depend on the history.
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    left, right, none = np.array([1, 1, 0, 0], bool), np.array([0, 0, 1, 1], bool), ~ALL
    rng = np.random.default_rng(4)
    for mask in (ALL, left, ALL, right, none, right, ALL, left):
        state = RigidBodyState(position_m=np.array([0.0, 0.0, 0.9]) + 0.02 * rng.normal(size=3))
        qdd_des = rng.normal(size=6)
        sol = qp.solve(state, qdd_des, FEET, mask, UP)
        fresh = ContactQp(BODY, ContactQpSettings(solver=solver)).solve(
            state, qdd_des, FEET, mask, UP
        )
        assert sol.outcome is fresh.outcome
        np.testing.assert_allclose(
            sol.contact_wrench, fresh.contact_wrench, atol=1e-3 * BODY.mass_kg * G
        )
        np.testing.assert_array_equal(sol.forces_n[~mask], 0.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solve_of_a_hard_sequence_keeps_the_physics_invariants(solver):
    # The schedule without a cold rerun of a failed warm start (docs/simulation.md): warm
    # starts from extreme steps, stance switches, flights and pushes must still give
    # forces in the cones and the Newton-Euler equation, and recover to the m g balance.
    qp = ContactQp(BODY, ContactQpSettings(solver=solver))
    rng = np.random.default_rng(21)
    masks = [ALL, np.array([1, 1, 0, 0], bool), np.array([0, 0, 1, 1], bool), ~ALL]
    weight = BODY.mass_kg * G
    outcomes = []
    for k in range(120):
        state = RigidBodyState(
            position_m=np.array([0.0, 0.0, 0.9]) + 0.05 * rng.normal(size=3),
            rotation=so3_exp(0.2 * rng.normal(size=3)),
            linear_velocity_mps=rng.normal(size=3),
            angular_velocity_radps=2.0 * rng.normal(size=3),
        )
        scale = 300.0 if k % 7 == 3 else 3.0  # an extreme step now and then
        qdd_des = scale * rng.normal(size=6)
        push = np.concatenate([200.0 * rng.normal(size=3), 20.0 * rng.normal(size=3)])
        mask = masks[k % len(masks)] if k % 5 else masks[rng.integers(3)]
        sol = qp.solve(state, qdd_des, FEET, mask, UP, push if k % 4 == 0 else None)
        outcomes.append(sol.outcome)
        assert sol.outcome is not QpOutcome.BALLISTIC
        slack, f_n = _cone_slack(sol.forces_n, UP, 1.0)
        assert np.all(slack >= -1e-9 * weight)
        assert np.all(f_n >= -1e-9 * weight)
        np.testing.assert_array_equal(sol.forces_n[~mask], 0.0)
        wrench = sol.contact_wrench + (push if k % 4 == 0 else 0.0)
        np.testing.assert_allclose(
            mass_matrix(BODY, state.rotation) @ sol.acceleration + bias_wrench(BODY, state),
            wrench,
            atol=1e-8 * weight,
        )
        np.testing.assert_allclose(sol.forces_n.sum(0), sol.contact_wrench[:3], atol=1e-9)
        # After any of these, standing still is solved and carries exactly the weight.
        rest = qp.solve(_standing(), np.zeros(6), FEET, ALL, UP)
        assert rest.outcome is QpOutcome.SOLVED
        assert rest.forces_n.sum(0)[2] == pytest.approx(weight, rel=0.01)
    assert outcomes.count(QpOutcome.SOLVED) >= 0.95 * sum(
        o is not QpOutcome.NO_CONTACT for o in outcomes
    )


def test_box_iteration_cap_gives_the_projected_fallback_and_a_cold_restart():
    qp = ContactQp(BODY, ContactQpSettings(solver="box", box_max_iter=1))
    qdd_des = np.array([5.0, 0, 30.0, 0, 20.0, 0])
    sol = qp.solve(_standing(), qdd_des, FEET, ALL, UP)
    assert sol.outcome is QpOutcome.PROJECTED
    assert sol.fallback
    assert sol.status == "max_iter"
    slack, f_n = _cone_slack(sol.forces_n, UP, 1.0)
    assert np.all(slack >= -1e-9)
    assert np.all(f_n >= 0)
    state = _standing()
    np.testing.assert_allclose(
        mass_matrix(BODY, state.rotation) @ sol.acceleration + bias_wrench(BODY, state),
        sol.contact_wrench,
        atol=1e-8 * BODY.mass_kg * G,
    )
    np.testing.assert_array_equal(qp.box_cache.warm, 0)  # the next solve starts cold


def test_box_and_osqp_agree_and_box_warm_starts_do_not_change_the_answer():
    rng = np.random.default_rng(11)
    osqp, box = (ContactQp(BODY, ContactQpSettings(solver=s)) for s in SOLVERS)
    left = np.array([1, 1, 0, 0], bool)
    for k in range(40):
        state = RigidBodyState(
            position_m=np.array([0.0, 0.0, 0.9]) + 0.02 * rng.normal(size=3),
            rotation=so3_exp(0.1 * rng.normal(size=3)),
        )
        qdd_des, mask = rng.normal(size=6), (ALL if k % 3 else left)
        warm = box.solve(state, qdd_des, FEET, mask, UP)
        cold = ContactQp(BODY, ContactQpSettings(solver="box")).solve(
            state, qdd_des, FEET, mask, UP
        )
        assert warm.outcome is cold.outcome is QpOutcome.SOLVED
        assert warm.status == "converged"
        np.testing.assert_allclose(warm.forces_n, cold.forces_n, atol=1e-9 * BODY.mass_kg * G)
        ref = osqp.solve(state, qdd_des, FEET, mask, UP)
        np.testing.assert_allclose(
            warm.contact_wrench, ref.contact_wrench, atol=1e-3 * BODY.mass_kg * G
        )


def test_unknown_solver_raises_naming_the_choices():
    with pytest.raises(ValueError, match=r"solver 'gurobi': choose one of \('osqp', 'box'\)"):
        ContactQpSettings(solver="gurobi")
    with pytest.raises(ValueError, match="box_max_iter"):
        ContactQpSettings(solver="box", box_max_iter=0)
