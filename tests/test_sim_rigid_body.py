"""Rigid-body dynamics and integrator: ballistic flight, torque-free rotation, impulses."""

import numpy as np
import pytest

from srb_env.sim.rigid_body import (
    STANDARD_GRAVITY,
    RigidBodyParams,
    RigidBodyState,
    angular_momentum,
    bias_wrench,
    integrate,
    linear_momentum,
    mass_matrix,
    wrench_of_point_force,
)
from srb_env.spatial import mat3_mul, mat3_tvec, mat3_vec, so3_exp, so3_exp_one, so3_log_one

G = STANDARD_GRAVITY
DT = 1 / 120
BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))


def _state(v=(1.2, -0.3, 2.5), w=(0.4, -1.1, 2.0)):
    return RigidBodyState(
        position_m=np.array([0.1, 0.2, 1.0]),
        rotation=so3_exp(np.array([0.3, -0.2, 0.9])),
        linear_velocity_mps=np.array(v),
        angular_velocity_radps=np.array(w),
    )


def test_ballistic_flight_is_the_exact_semi_implicit_euler_parabola():
    state, start = _state(), _state()
    n = 120
    for _ in range(n):
        integrate(BODY, state, np.zeros(6), DT)
    t = n * DT
    g = np.array([0.0, 0.0, -G])
    np.testing.assert_allclose(
        state.linear_velocity_mps, start.linear_velocity_mps + g * t, atol=1e-12
    )
    closed = start.position_m + start.linear_velocity_mps * t + 0.5 * g * t**2
    # Velocity-first Euler lies exactly 0.5 |g| dt t below the parabola (its known
    # first-order offset, which vanishes as dt -> 0).
    np.testing.assert_allclose(state.position_m - closed, 0.5 * g * DT * t, atol=1e-12)


def test_spherical_body_rotates_at_constant_rate():
    body = RigidBodyParams(10.0, 0.8 * np.eye(3))
    state, start = _state(), _state()
    for _ in range(240):
        integrate(body, state, np.zeros(6), DT)
    w = start.angular_velocity_radps
    np.testing.assert_allclose(state.angular_velocity_radps, w, atol=1e-12)
    np.testing.assert_allclose(state.rotation, so3_exp(w * 240 * DT) @ start.rotation, atol=1e-10)


def _rotational_energy(state):
    return 0.5 * state.angular_velocity_radps @ angular_momentum(BODY, state)


def test_torque_free_general_body_conserves_angular_momentum_and_nearly_energy():
    state = _state()
    momentum0, energy0 = angular_momentum(BODY, state), _rotational_energy(state)
    worst = 0.0
    for _ in range(360):  # 3 s of tumbling about a non-principal axis
        integrate(BODY, state, np.zeros(6), DT)
        np.testing.assert_allclose(state.rotation.T @ state.rotation, np.eye(3), atol=1e-12)
        worst = max(worst, abs(_rotational_energy(state) - energy0))
    np.testing.assert_allclose(angular_momentum(BODY, state), momentum0, rtol=1e-12, atol=1e-12)
    # Energy is not an exact invariant of the integrator; its error stays small (the
    # plain explicit rotation update would exceed this bound).
    assert worst <= 1e-4 * energy0


@pytest.mark.parametrize("offset", [np.zeros(3), np.array([0.1, -0.25, 0.4])])
def test_push_changes_momenta_by_its_impulse(offset):
    state = _state()
    p0, l0 = linear_momentum(BODY, state), angular_momentum(BODY, state)
    force, steps = np.array([200.0, -80.0, 30.0]), 24  # 200 N-ish for 0.2 s
    for _ in range(steps):
        integrate(
            BODY,
            state,
            wrench_of_point_force(state.position_m, force, state.position_m + offset),
            DT,
        )
    duration = steps * DT
    gravity_impulse = BODY.mass_kg * np.array([0.0, 0.0, -G]) * duration
    np.testing.assert_allclose(
        linear_momentum(BODY, state) - p0, force * duration + gravity_impulse, atol=1e-9
    )
    np.testing.assert_allclose(
        angular_momentum(BODY, state) - l0, np.cross(offset, force) * duration, atol=1e-9
    )


def test_newton_euler_terms_reproduce_the_integrators_velocity_change():
    state = _state()
    wrench = np.array([10.0, 0.0, 300.0, 5.0, -2.0, 1.0])
    m, b = mass_matrix(BODY, state.rotation), bias_wrench(BODY, state)
    np.testing.assert_allclose(m, m.T)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    qdd = np.linalg.solve(m, wrench - b)
    before = np.concatenate([state.linear_velocity_mps, state.angular_velocity_radps])
    h = 1e-7
    integrate(BODY, state, wrench, h)
    after = np.concatenate([state.linear_velocity_mps, state.angular_velocity_radps])
    np.testing.assert_allclose((after - before) / h, qdd, rtol=1e-5, atol=1e-5)


def test_invalid_parameters_and_states_raise():
    with pytest.raises(ValueError, match="mass_kg"):
        RigidBodyParams(0.0, np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        RigidBodyParams(1.0, np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="rotation"):
        RigidBodyState(rotation=np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="position_m"):
        RigidBodyState(position_m=np.array([0.0, np.nan, 0.0]))


def test_compiled_3x3_helpers_match_numpy():
    # The integrator's and the QP's 3x3 maths are compiled kernels (see srb_env.spatial).
    rng = np.random.default_rng(2)
    a, b, v = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=3)
    np.testing.assert_allclose(mat3_mul(a, b), a @ b, atol=1e-14)
    np.testing.assert_allclose(mat3_vec(a, v), a @ v, atol=1e-14)
    np.testing.assert_allclose(mat3_tvec(a, v), a.T @ v, atol=1e-14)
    for omega in (v, 1e-9 * v, np.zeros(3)):
        np.testing.assert_allclose(so3_exp_one(omega), so3_exp(omega), atol=1e-15)
        np.testing.assert_allclose(so3_log_one(so3_exp(omega)), omega, atol=1e-12)
