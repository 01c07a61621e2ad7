"""Pure maths of the SRBTrack env: landing targets (eq. 1, 4), feet, reference clock,
phase (eq. 5), action scaling, termination, reward, observation."""

import dataclasses
import math

import numpy as np
import pytest

from srb_env.reference import load_reference, sample_reference
from srb_env.reference.schedule import mean_speed_mps, next_touchdown_s, touchdown_times_s
from srb_env.sim.feet import (
    FeetState,
    FootState,
    advance_feet,
    contact_points,
    foot_offset_vector,
    landing_targets,
    landing_yaws,
)
from srb_env.sim.reference_clock import ReferenceClock, ReferenceState
from srb_env.sim.rigid_body import StateRecord
from srb_env.spatial import matrix_to_quat_xyzw, so3_exp, yaw_matrix
from srb_env.task.action import ACTION_DIM, ACTION_SCALE, scale_action
from srb_env.task.config import TaskConfig
from srb_env.task.observation import (
    AHEAD_DISTANCES_M,
    OBS_DIM,
    OBS_NAMES,
    observation_vector,
    quat_xyzw_one,
)
from srb_env.task.phase import (
    PhaseParams,
    ballistic_flight_scale,
    contact_timing_scale,
    stride_scale,
)
from srb_env.task.push import PushSchedule
from srb_env.task.reward import RewardWeights, reward_terms
from srb_env.task.termination import height_bounds_m, termination_reason
from srb_env.terrain import make_terrain


def _body(position, rotation, linear, angular) -> StateRecord:
    return StateRecord(*(np.asarray(a, dtype=float) for a in (position, rotation, linear, angular)))


def _feet(xy, vel, yaw, stance=(False, False)) -> FeetState:
    particles = np.zeros((2, 3, 2))
    particles[:, :2, 0], particles[:, :2, 1], particles[:, 2, 0] = xy, vel, yaw
    return FeetState(particles, np.array(stance))


def _observation(body, terrain, feet_xy, feet_vel, feet_yaw, phase, target_heading):
    feet = _feet(feet_xy, feet_vel, feet_yaw)
    return observation_vector(body, feet, float(phase), float(target_heading), terrain.surface)


def test_zero_action_lands_on_the_reference_landing_spot_when_on_the_reference():
    # Eq. 1 with eq. 4: p = p_hat and R_yaw = R_hat_yaw give f_check = f_hat.
    ref_com, ref_yaw = np.array([1.0, 2.0, 0.9]), 0.7
    landing = np.array([[1.5, 2.3, 0.0], [0.8, 1.6, 0.0]])
    o = foot_offset_vector(ref_com, ref_yaw, landing)
    np.testing.assert_allclose(
        landing_targets(ref_com, ref_yaw, np.zeros((2, 2)), o), landing[:, :2]
    )


def test_landing_target_moves_with_the_simulated_com_and_heading():
    ref_com, ref_yaw = np.zeros(3), 0.0
    landing = np.array([[0.5, 0.1, 0.0], [0.0, -0.1, 0.0]])
    o = foot_offset_vector(ref_com, ref_yaw, landing)
    com, yaw = np.array([3.0, 1.0, 0.8]), math.pi / 2
    action = np.array([[0.1, 0.0], [0.0, 0.0]])
    target = landing_targets(com, yaw, action, o)
    # Heading frame x is world +y after a quarter turn: (0.6, 0.1) -> (-0.1, 0.6).
    np.testing.assert_allclose(target[0], [3.0 - 0.1, 1.0 + 0.6], atol=1e-12)
    np.testing.assert_allclose(landing_yaws(0.5, 0.2, np.array([0.3, 0.1])), [0.6, 0.4])


def test_swing_foot_converges_to_its_target_and_stance_foot_stays():
    feet = FootState()
    feet.reset(np.zeros((2, 2)), np.zeros(2), stance=[True, False])
    target = np.array([[1.0, 1.0, 0.5], [0.6, -0.2, 3.0]])
    for _ in range(24):  # 0.2 s at 120 Hz, twenty time constants of the alpha = 8 filter
        advance_feet(feet.record, target, feet.filter_record(1 / 120))
    np.testing.assert_array_equal(feet.xy_m[0], [0.0, 0.0])
    np.testing.assert_allclose(feet.xy_m[1], target[1, :2], atol=1e-4)
    assert abs(feet.yaw_rad[1] - 3.0) < 1e-3  # turned the short way, wrapped
    assert np.all(feet.vel_mps[0] == 0)


def test_contact_points_sit_on_the_terrain():
    terrain = make_terrain("slope", angle_deg=10.0)
    offsets = np.array([[[0.1, 0.0, 0.02], [-0.1, 0.0, 0.02]]] * 2)
    points, normals = contact_points(
        np.array([[1.0, 0.0], [2.0, 0.5]]), np.array([0.0, math.pi / 2]), offsets, terrain
    )
    np.testing.assert_allclose(points[:, 2], terrain.height_m(points[:, :2]))
    np.testing.assert_allclose(points[2, :2], [2.0, 0.6], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_next_touchdown_wraps_cycles():
    td = [0.2, 0.9]
    assert next_touchdown_s(td, 0.1, 1.0, loop=True) == pytest.approx(0.2)
    assert next_touchdown_s(td, 0.2, 1.0, loop=True) == pytest.approx(0.2)
    assert next_touchdown_s(td, 0.95, 1.0, loop=True) == pytest.approx(1.2)
    assert next_touchdown_s(td, 3.5, 1.0, loop=True) == pytest.approx(3.9)
    assert next_touchdown_s(td, -0.5, 1.0, loop=True) == pytest.approx(-0.1)
    assert next_touchdown_s(td, 0.5, 1.0, loop=False) == pytest.approx(0.9)
    assert next_touchdown_s(td, 0.95, 1.0, loop=False) == math.inf
    assert next_touchdown_s([], 0.0, 1.0, loop=True) == math.inf


def test_walk_touchdowns_are_the_reference_schedule(walk):
    ref = load_reference(walk)
    for foot, td in enumerate(touchdown_times_s(ref)):
        assert len(td) >= 1
        for t in td:
            sample = sample_reference(ref, [t - 1e-3, t + 1e-3])
            assert not sample.contact[0, foot]
            assert sample.contact[1, foot]
    assert mean_speed_mps(ref) == pytest.approx(np.linalg.norm(ref.cycle_offset_m) / ref.duration_s)


def test_phase_rate_rules():
    assert stride_scale(0.0, 1.0) == 1.0
    assert stride_scale(0.5, 2.0, beta=0.4) == pytest.approx(1.4)  # eq. 5
    p = PhaseParams()
    assert contact_timing_scale(0.06, True, True, p) == 0.5  # late: 0.05 m above
    assert contact_timing_scale(0.04, True, True, p) == 1.0
    assert contact_timing_scale(0.06, False, True, p) == 1.0  # no touch-down due
    assert contact_timing_scale(-0.11, False, True, p) == 2.0  # early: 0.1 m below
    assert contact_timing_scale(-0.11, False, False, p) == 1.0
    with pytest.raises(ValueError, match="beta"):
        PhaseParams(beta=-1.0).checked()
    with pytest.raises(ValueError, match=r"phase_params.*unknown"):
        TaskConfig(phase_params={"betta": 0.3})
    with pytest.raises(TypeError, match="ballistic_flight must be a bool"):
        PhaseParams(ballistic_flight=1).checked()


def test_ballistic_flight_rate_lands_the_reference_with_the_body():
    g, up_mps, left_s = 9.81, 1.0, 0.3  # 0.3 s to the touch-down, past the apex (0.1 s)
    # on the reference: both land together at the nominal rate
    assert ballistic_flight_scale(0.0, up_mps, up_mps, left_s, g) == pytest.approx(1.0)
    # 5 cm low: the body lands t earlier, with e + v t - g t^2 / 2 = landing height
    fast = ballistic_flight_scale(-0.05, up_mps, up_mps, left_s, g)
    fall_s = left_s / fast
    landing_m = up_mps * left_s - g * left_s**2 / 2
    assert 1.0 < fast < 2.0
    assert -0.05 + up_mps * fall_s - g * fall_s**2 / 2 == pytest.approx(landing_m)
    assert 0.5 < ballistic_flight_scale(0.05, up_mps, up_mps, left_s, g) < 1.0
    # below the landing height and falling, or a body that cannot rise to it: at once
    assert ballistic_flight_scale(-1.0, -1.0, up_mps, left_s, g) == 2.0
    assert ballistic_flight_scale(-0.5, 0.5, 3.0, left_s, g) == 2.0
    assert ballistic_flight_scale(2.0, 0.0, up_mps, left_s, g) == 0.5  # far above: slowest


def test_action_is_clipped_scaled_and_nan_is_named():
    a = scale_action(np.array([2.0, -0.5, 0, 0, 1, 0, 0, 0, 0, -3.0]))
    np.testing.assert_allclose(a.landing_xy_m, [[ACTION_SCALE, -0.1], [0.0, 0.0]])
    np.testing.assert_allclose(a.linear_velocity_mps, [ACTION_SCALE, 0, 0])
    np.testing.assert_allclose(a.angular_velocity_radps, [0, 0, -ACTION_SCALE])
    bad = np.zeros(ACTION_DIM)
    bad[5] = np.nan
    bad[7] = -np.inf
    with pytest.raises(ValueError, match=r"linear_velocity_offset_y\[5\]=nan.*angular"):
        scale_action(bad)
    with pytest.raises(ValueError, match="shape"):
        scale_action(np.zeros(9))


def test_termination_follows_the_supplement():
    assert height_bounds_m(0.9) == (0.2, 2.0)  # min(0.7 * 0.9, 0.2) = 0.2 as printed
    assert height_bounds_m(0.2) == pytest.approx((0.14, 2.0))
    assert termination_reason(0.5, 0.9, 1.0) is None
    assert termination_reason(0.19, 0.9, 1.0) == "com_too_low"
    assert termination_reason(2.1, 0.9, 1.0) == "com_too_high"
    assert termination_reason(float("nan"), 0.9, 1.0) == "com_too_low"
    assert termination_reason(0.9, 0.9, math.cos(math.radians(71))) == "tilted"
    assert termination_reason(0.9, 0.9, math.cos(math.radians(69))) is None


def _reference_state(position, rotation, linear, angular, stance) -> ReferenceState:
    return ReferenceState(
        0.0, 0.0, np.asarray(position, float), np.asarray(linear, float),
        np.asarray(rotation, float), np.asarray(angular, float), np.asarray(stance),
        np.zeros((2, 3)), np.zeros(2),
    )  # fmt: skip


def test_reward_is_one_on_the_reference_and_decreases_with_error():
    rot = yaw_matrix(0.3)
    pts = np.zeros((2, 2, 2))
    state = (np.array([0, 0, 0.9]), rot, np.ones(3), np.zeros(3))
    now = _reference_state(*state, [True, False])
    weights = RewardWeights()
    exact = reward_terms(_body(*state), pts, now, state[0], pts, 0.3, weights)
    assert exact.reward == pytest.approx(1.0)
    moved = _body(np.array([0.1, 0, 0.9]), so3_exp(np.array([0.0, 0.3, 0.0])) @ rot, *state[2:])
    off = reward_terms(moved, pts, now, state[0], pts, 0.3, weights)
    assert 0 < off.reward < 1
    assert off.e_com == pytest.approx(0.01)
    assert off.e_rot == pytest.approx(0.09)
    assert off.e_feet == pytest.approx(0.01)  # the points moved 0.1 m relative to the COM


def test_observation_layout_in_the_heading_frame():
    assert OBS_DIM == len(OBS_NAMES) == 27 + len(AHEAD_DISTANCES_M)
    state = _body([1.0, 2.0, 0.9], yaw_matrix(math.pi / 2), [0.0, 1.0, 0.0], np.zeros(3))
    feet_xy = np.array([[1.0, 2.5], [0.9, 2.0]])
    obs = _observation(
        state, make_terrain("flat"), feet_xy, np.zeros((2, 2)), np.array([1.6, 1.5]), 0.0, 1.6
    )
    assert obs.dtype == np.float32
    assert obs.shape == (OBS_DIM,)
    assert obs[0] == pytest.approx(0.9)
    np.testing.assert_allclose(obs[1:5], [0, 0, 0, 1], atol=1e-7)  # upright, no relative yaw
    np.testing.assert_allclose(obs[5:8], [1, 0, 0], atol=1e-7)  # moving forward
    np.testing.assert_allclose(obs[11:14], [0.5, 0.0, -0.9], atol=1e-6)  # left foot ahead
    np.testing.assert_allclose(obs[17:20], [0.0, 0.1, -0.9], atol=1e-6)  # right foot left
    assert obs[16] == pytest.approx(1.6 - math.pi / 2, abs=1e-6)
    np.testing.assert_allclose(obs[27:], 0.0)
    slope = _observation(
        state,
        make_terrain("slope", angle_deg=10.0, uphill_yaw_deg=90.0),
        feet_xy,
        np.zeros((2, 2)),
        np.zeros(2),
        0.0,
        0.0,
    )
    np.testing.assert_allclose(
        slope[27:], np.tan(np.radians(10)) * np.array(AHEAD_DISTANCES_M), rtol=1e-5
    )


@pytest.mark.parametrize("loop", [True, False])
def test_reference_clock_equals_sample_reference(clip, loop):
    ref = dataclasses.replace(load_reference(clip), loop=loop)
    track = ReferenceClock(ref)
    times = np.concatenate(
        [np.linspace(-0.5, 3 * ref.duration_s, 97), ref.times_s[:5], [ref.duration_s]]
    )
    batch = sample_reference(ref, times)
    for n, t in enumerate(times):
        now = track.at(float(t))
        assert now.phase_rad == pytest.approx(batch.phase_rad[n], abs=1e-12)
        for name in ("com_pos_m", "com_vel_mps", "rot", "ang_vel_radps", "foot_pos_m"):
            np.testing.assert_allclose(getattr(now, name), getattr(batch, name)[n], atol=1e-12)
        np.testing.assert_allclose(now.foot_yaw_rad, batch.foot_yaw_rad[n], atol=1e-12)
        np.testing.assert_array_equal(now.contact, batch.contact[n])
    # Landing: the feet's reference state at their next touch-down.
    tau = 0.3 * ref.duration_s
    td = track.next_touchdowns_s(tau)
    pos, yaw = track.landing(td, tau)
    for j in range(2):
        at = sample_reference(ref, td[j] if np.isfinite(td[j]) else tau)
        np.testing.assert_allclose(pos[j], at.foot_pos_m[0, j], atol=1e-12)
        assert yaw[j] == pytest.approx(at.foot_yaw_rad[0, j], abs=1e-12)


def test_quaternion_fast_path_matches_spatial():
    rng = np.random.default_rng(0)
    for omega in [*rng.normal(size=(20, 3)), np.zeros(3), np.array([np.pi - 1e-9, 0, 0])]:
        rot = so3_exp(omega)
        q = quat_xyzw_one(rot)
        ref = matrix_to_quat_xyzw(rot)
        assert q[3] >= 0
        np.testing.assert_allclose(q, ref if ref[3] > 1e-6 else np.sign(ref @ q) * ref, atol=1e-9)


def test_push_schedule_start_steps():
    every = PushSchedule(interval_s=0.5)
    assert [s for s in range(100) if every.starts_at_step(s, 60.0)] == [30, 60, 90]
    listed = PushSchedule(times_s=(1.0, 0.26))
    assert listed.times_s == (0.26, 1.0)
    assert [s for s in range(100) if listed.starts_at_step(s, 60.0)] == [16, 60]
    given = PushSchedule(force_n=10.0, direction=(0.0, 3.0, 4.0))
    np.testing.assert_allclose(given.force_vector_n(np.random.default_rng(0)), [0, 6, 8])
    assert PushSchedule.from_config(listed.to_dict()) == listed


def test_observation_is_invariant_to_world_yaw_and_horizontal_shift():
    # Heading-frame entries must not change when the whole scene turns about z and slides.
    rng = np.random.default_rng(1)
    rot = so3_exp(rng.normal(scale=0.3, size=3))
    state = _body([0.3, -0.2, 0.9], rot, rng.normal(size=3), rng.normal(size=3))
    feet_xy, feet_vel, feet_yaw = (
        rng.normal(size=(2, 2)),
        rng.normal(size=(2, 2)),
        rng.normal(size=2),
    )
    flat = make_terrain("flat")
    base = _observation(state, flat, feet_xy, feet_vel, feet_yaw, 1.0, 0.4)
    turn, shift = 2.5, np.array([4.0, -7.0])
    turn_z = yaw_matrix(turn)
    moved = _body(
        np.append(turn_z[:2, :2] @ state.position_m[:2] + shift, state.position_m[2]),
        turn_z @ rot,
        turn_z @ state.linear_velocity_mps,
        turn_z @ state.angular_velocity_radps,
    )
    obs = _observation(
        moved,
        flat,
        feet_xy @ turn_z[:2, :2].T + shift,
        feet_vel @ turn_z[:2, :2].T,
        feet_yaw + turn,
        1.0,
        0.4 + turn,
    )
    np.testing.assert_allclose(obs, base, atol=2e-6)
