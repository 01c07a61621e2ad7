"""SRB simulator: PD desired acceleration, standing balance, pushes, determinism."""

import numpy as np
import pytest

from srb_env.sim.contact_qp import QpOutcome
from srb_env.sim.rigid_body import (
    STANDARD_GRAVITY,
    RigidBodyParams,
    RigidBodyState,
    angular_momentum,
    linear_momentum,
    wrench_of_point_force,
)
from srb_env.sim.srb_sim import PdGains, SrbSimulator, desired_acceleration, pd_gains
from srb_env.spatial import so3_exp

G = STANDARD_GRAVITY
DT = 1 / 120
BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
FEET = np.array([[0.12, 0.1, 0.0], [-0.12, 0.1, 0.0], [0.12, -0.1, 0.0], [-0.12, -0.1, 0.0]])
UP = np.tile([0.0, 0.0, 1.0], (4, 1))
ALL = np.ones(4, dtype=bool)
START = np.array([0.0, 0.0, 0.9])


def test_desired_acceleration_terms_and_frames():
    state = RigidBodyState(position_m=START, rotation=so3_exp(np.array([0.0, 0.0, 0.3])))
    # At the reference with the target velocity: nothing to correct.
    np.testing.assert_allclose(
        desired_acceleration(state, START, state.rotation, np.zeros(6)), 0.0, atol=1e-12
    )
    # Reference yawed +0.1 rad further about world z: angular term is +kp * 0.1 about z,
    # whatever the current heading (world-frame error).
    ref = so3_exp(np.array([0.0, 0.0, 0.4]))
    acc = desired_acceleration(
        state,
        START + np.array([0.01, 0, 0]),
        ref,
        np.array([0, 0, 0, 0.2, 0, 0]),
        pd_gains(100.0, 10.0),
    )
    np.testing.assert_allclose(acc, [1.0, 0.0, 0.0, 2.0, 0.0, 10.0], atol=1e-9)
    # Clamp per component at +-limit.
    far = desired_acceleration(
        state, START + np.array([10.0, 0, 0]), state.rotation, np.zeros(6), PdGains(acc_limit=400)
    )
    assert far[0] == 400.0


def test_the_yaw_row_takes_its_own_gains_and_the_others_stay():
    state = RigidBodyState(
        position_m=START,
        rotation=so3_exp(np.array([0.0, 0.0, 0.3])),
        angular_velocity_radps=np.array([0.1, -0.2, 0.5]),
    )
    ref = so3_exp(np.array([0.05, 0.0, 0.4]))  # tilted and yawed further
    args = (state, START + np.array([0.01, 0.02, 0.0]), ref, np.array([0, 0, 0, 0.2, 0, 1.0]))
    same = desired_acceleration(*args, pd_gains(100.0, 10.0))
    yaw = desired_acceleration(*args, pd_gains(100.0, 10.0, 300.0, 35.0))
    np.testing.assert_array_equal(yaw[:5], same[:5])
    error_z = (same[5] - 10.0 * (1.0 - 0.5)) / 100.0  # the rotation error's z component
    assert error_z == pytest.approx(0.1, abs=0.01)
    assert yaw[5] == pytest.approx(300.0 * error_z + 35.0 * (1.0 - 0.5), rel=1e-12)


def test_standing_under_the_pd_law_stays_put_and_carries_the_weight():
    sim = SrbSimulator(BODY, RigidBodyState(position_m=START))
    for _ in range(120):
        qdd = desired_acceleration(sim.state, START, np.eye(3), np.zeros(6))
        result = sim.step(qdd, FEET, ALL, UP, DT)
        assert result.outcome is QpOutcome.SOLVED
    assert result.forces_n.sum(0)[2] == pytest.approx(BODY.mass_kg * G, rel=0.01)
    np.testing.assert_allclose(sim.state.position_m, START, atol=1e-3)


@pytest.mark.parametrize("offset", [np.zeros(3), np.array([0.0, 0.2, 0.3])])
def test_push_in_flight_changes_momenta_by_its_impulse(offset):
    state = RigidBodyState(position_m=START, linear_velocity_mps=np.array([1.0, 0.0, 2.0]))
    sim = SrbSimulator(BODY, state)
    p0, l0 = linear_momentum(BODY, sim.state), angular_momentum(BODY, sim.state)
    force, steps = np.array([200.0, 50.0, 0.0]), 24  # the authors' default push: 200 N, 0.2 s
    for _ in range(steps):
        point = sim.state.position_m + offset
        wrench = wrench_of_point_force(sim.state.position_m, force, point)
        result = sim.step(np.zeros(6), FEET, np.zeros(4, bool), UP, DT, wrench)
        assert result.outcome is QpOutcome.NO_CONTACT
    duration = steps * DT
    expected = (force + BODY.mass_kg * np.array([0.0, 0.0, -G])) * duration
    np.testing.assert_allclose(linear_momentum(BODY, sim.state) - p0, expected, atol=1e-9)
    np.testing.assert_allclose(
        angular_momentum(BODY, sim.state) - l0, np.cross(offset, force) * duration, atol=1e-9
    )


def test_simulation_is_bit_identical_across_runs():
    def run():
        sim = SrbSimulator(BODY, RigidBodyState(position_m=START))
        rng = np.random.default_rng(5)
        trace = []
        for k in range(90):
            mask = ALL if (k // 15) % 2 == 0 else np.array([True, False, False, True])
            qdd = desired_acceleration(
                sim.state, START + 0.05 * rng.normal(size=3), np.eye(3), np.zeros(6)
            )
            push = np.array([150.0, 0.0, 0.0, 0.0, 0.0, 0.0]) if 30 <= k < 40 else None
            res = sim.step(qdd, FEET, mask, UP, DT, push)
            trace.append(
                np.concatenate(
                    [sim.state.position_m, sim.state.rotation.ravel(), res.forces_n.ravel()]
                )
            )
        return np.array(trace)

    np.testing.assert_array_equal(run(), run())


def test_bad_step_length_raises():
    sim = SrbSimulator(BODY, RigidBodyState(position_m=START))
    with pytest.raises(ValueError, match="dt_s"):
        sim.step(np.zeros(6), FEET, ALL, UP, 0.0)
