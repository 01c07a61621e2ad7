"""LQR particle filter: gain, exact ZOH step, no overshoot, C1 paths, angle wrap."""

import numpy as np
import pytest
import scipy.linalg

from srb_env.sim.lqr_filter import (
    LqrParticleFilter,
    closed_loop_transition,
    lqr_gain,
    lqr_gain_closed_form,
)


@pytest.mark.parametrize(
    ("q_pos", "q_vel", "r"), [(1e8, 2e4, 1.0), (1e8, 0.0, 1.0), (1e4, 50.0, 3.0)]
)
def test_gain_solves_the_riccati_equation_and_matches_closed_form(q_pos, q_vel, r):
    gain = lqr_gain(q_pos, q_vel, r)
    np.testing.assert_allclose(gain, lqr_gain_closed_form(q_pos, q_vel, r), rtol=1e-9)
    # P from the gain's closed form must satisfy A^T P + P A - P B R^-1 B^T P + Q = 0.
    a, b = np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]])
    p = scipy.linalg.solve_continuous_are(a, b, np.diag([q_pos, q_vel]), np.array([[r]]))
    residual = a.T @ p + p @ a - p @ b @ b.T @ p / r + np.diag([q_pos, q_vel])
    assert np.abs(residual).max() < 1e-6 * q_pos
    np.testing.assert_allclose(b.T @ p / r, gain[None, :], rtol=1e-9)


def test_zoh_transition_equals_fine_integration_of_the_closed_loop():
    gain = lqr_gain(1e6, 2e3, 1.0)
    phi = closed_loop_transition(gain, 0.01)
    s = np.array([0.3, -1.0])
    h = 1e-6
    for _ in range(10_000):  # RK-free check: tiny explicit steps of s' = (A - BK) s
        s = s + h * np.array([s[1], -gain @ s])
    np.testing.assert_allclose(phi @ np.array([0.3, -1.0]), s, rtol=1e-4, atol=1e-6)


def test_default_filter_reaches_a_step_target_without_overshoot():
    filt = LqrParticleFilter([False, False])  # alpha = 8, critically damped
    state = np.zeros((2, 2))
    target = np.array([0.5, -0.2])
    path = []
    for _ in range(60):  # 0.5 s at 120 Hz
        state = filt.step(state, target, 1 / 120)
        path.append(state[:, 0].copy())
    path = np.array(path)
    np.testing.assert_allclose(path[-1], target, atol=1e-9)
    # Monotone approach, never past the target (bound 1e-12 m, round-off).
    assert np.all(np.diff(path[:, 0]) >= -1e-12)
    assert path[:, 0].max() <= 0.5 + 1e-12
    assert np.all(np.diff(path[:, 1]) <= 1e-12)
    assert path[:, 1].min() >= -0.2 - 1e-12


def test_underdamped_choice_overshoots_by_the_textbook_amount():
    filt = LqrParticleFilter([False], q_vel=0.0)  # damping 1/sqrt(2): exp(-pi) = 4.3%
    state, peak = np.zeros((1, 2)), 0.0
    for _ in range(2000):
        state = filt.step(state, np.array([1.0]), 1e-4)
        peak = max(peak, state[0, 0])
    assert peak - 1.0 == pytest.approx(np.exp(-np.pi), rel=1e-3)


def test_path_is_c1_when_the_target_jumps():
    filt = LqrParticleFilter([False], alpha=4.0)
    dt = 1e-4
    state, xs, vs = np.zeros((1, 2)), [], []
    for k in range(4000):
        target = np.array([1.0 if (k // 1000) % 2 == 0 else -1.0])  # jumps every 0.1 s
        state = filt.step(state, target, dt)
        xs.append(state[0, 0])
        vs.append(state[0, 1])
    xs, vs = np.array(xs), np.array(vs)
    # Velocity never jumps: its per-step change is bounded by the largest force times dt.
    max_force = filt.gain @ np.array([2.0, np.abs(vs).max()])
    assert np.abs(np.diff(vs)).max() <= max_force * dt
    # Position is the integral of the velocity (finite difference = mean of end speeds).
    np.testing.assert_allclose(np.diff(xs) / dt, 0.5 * (vs[1:] + vs[:-1]), atol=1e-3)


def test_heading_particles_take_the_short_way_across_pi():
    filt = LqrParticleFilter([True])
    state = np.array([[3.0, 0.0]])
    angles = []
    for _ in range(60):
        state = filt.step(state, np.array([-3.0]), 1 / 120)
        angles.append(state[0, 0])
    angles = np.array(angles)
    assert np.all(np.abs(angles) >= 3.0 - 1e-9)  # through +-pi, never through 0
    assert np.all((angles >= -np.pi) & (angles < np.pi))
    assert angles[-1] == pytest.approx(-3.0, abs=1e-9)


def test_vectorised_step_equals_per_particle_steps():
    periodic = np.array([False, False, True] * 2)
    filt = LqrParticleFilter(periodic)
    rng = np.random.default_rng(0)
    state, target = rng.normal(size=(6, 2)), rng.uniform(-3, 3, size=6)
    together = filt.step(state, target, 1 / 60)
    for i in range(6):
        alone = LqrParticleFilter(periodic[i : i + 1]).step(
            state[i : i + 1], target[i : i + 1], 1 / 60
        )
        np.testing.assert_allclose(together[i], alone[0], rtol=1e-14)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="q_pos"):
        lqr_gain(-1.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="dt_s"):
        LqrParticleFilter([False]).step(np.zeros((1, 2)), np.zeros(1), 0.0)
    with pytest.raises(ValueError, match="state"):
        LqrParticleFilter([False, True]).step(np.zeros((1, 2)), np.zeros(1), 0.01)
