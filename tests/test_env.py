"""SRBTrack Gymnasium envs: API checks, registration, keywords, determinism, bad actions,
zero-action survival on the flat walk, contact forces inside the friction cones, standing
forces carrying the weight, pushes."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import srb_env  # noqa: F401  (registers the ids)
from srb_env.envs import SRBTrackEnv
from srb_env.sim.substep import takeoff_yaw_rate
from srb_env.spatial import heading_rad, wrap_angle, yaw_matrix
from srb_env.task.observation import OBS_DIM
from tests.conftest import CMU_BVH, seeded_rollout

#: Zero-action survival on the flat walk, seeds 0-4 (s). Measured 2026-12-13:
#: 1.98, 1.53, 1.68, 3.52, 1.82 (mean 2.11); the floors sit slightly below.
WALK_ZERO_ACTION_MIN_S = 1.45
WALK_ZERO_ACTION_MEAN_S = 2.0


@pytest.fixture(scope="module")
def walk_env():
    return SRBTrackEnv(motion="walk", episode_s=20.0)


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value")
def test_gymnasium_env_checker_passes(walk_env):
    gym_check_env(walk_env, skip_render_check=True)


def test_sb3_env_checker_passes(walk_env):
    sb3_check_env(walk_env, warn=True)


@pytest.mark.parametrize("env_id", ["SRBTrack-Walk-v0", "SRBTrack-Run-v0", "SRBTrack-Jump-v0"])
def test_registered_ids_make_and_step(env_id):
    env = gym.make(env_id)
    obs, info = env.reset(seed=0)
    assert obs.shape == (OBS_DIM,)
    assert env.observation_space.contains(obs)
    obs, reward, _terminated, _truncated, info = env.step(env.action_space.sample())
    assert 0.0 <= reward <= 1.0
    assert np.isfinite(reward)
    assert {
        "contact_forces_n",
        "foot_contact",
        "qp_status",
        "qp_iterations",
        "qp_fallback",
        "phase_rad",
        "reference_com_pos_m",
    } <= set(info)


def test_any_motion_id_needs_a_motion():
    with pytest.raises(TypeError, match="needs a motion keyword"):
        gym.make("SRBTrack-v0")
    env = gym.make("SRBTrack-v0", motion="run")
    assert env.unwrapped.ref.name == "run"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"terrain": "lava"}, "valid kinds"),
        ({"terrain": {"kind": "slope", "tilt": 3}}, "valid parameters"),
        ({"terrain": {"angle_deg": 3}}, "'kind'"),
        ({"motion": "moonwalk"}, "walk"),
        ({"sim_hz": 100.0}, "integer multiple"),
        ({"render_mode": "human"}, "valid"),
        ({"episode_s": 0.0}, "episode_s"),
        ({"friction_mu": -1.0}, "friction_mu"),
        ({"action_scale": 0.0}, r"action_scale must be in \(0, 2\], got 0"),
        ({"action_scale": float("nan")}, "action_scale"),
        ({"capture_gain": -0.5}, "capture_gain must be finite and >= 0, got -0.5"),
        ({"capture_gain": 1.0, "gravity_mps2": 0.0}, "capture_gain needs gravity"),
        ({"path_pull_m": -0.1}, "path_pull_m must be finite and >= 0, got -0.1"),
        ({"path_pull_m": 0.1}, "path_pull_m 0.1 needs reference_anchor 'body' \\(got 'world'\\)"),
        ({"path_pull_m": 0.1, "reference_anchor": "root"}, "needs reference_anchor 'body'"),
        ({"max_normal_force_n": -1.0}, "must be None or a number > 0"),
        ({"max_normal_force_n": float("inf")}, "must be finite"),
        ({"qp_yaw_weight": 0.0}, "qp_yaw_weight must be finite and > 0, got 0"),
        ({"qp_yaw_weight": float("nan")}, "qp_yaw_weight must be finite, got nan"),
        ({"kp_yaw": -1.0}, "kp_yaw must be finite and >= 0, got -1"),
        ({"kd_yaw": float("nan")}, "kd_yaw must be finite, got nan"),
        ({"steer_inside_stance": True}, "needs reference_anchor 'root' and steer_lead_deg > 0"),
        (
            {"steer_inside_stance": True, "reference_anchor": "root"},
            r"steer_lead_deg > 0 \(got 'root', 0.0\)",
        ),
    ],
)
def test_bad_keywords_raise_with_the_valid_choices(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SRBTrackEnv(**{"motion": "walk", **kwargs})


def test_same_seed_same_trajectory():
    a = seeded_rollout(SRBTrackEnv(motion="walk"), 7, 60)
    b = seeded_rollout(SRBTrackEnv(motion="walk"), 7, 60)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    env = SRBTrackEnv(motion="walk")
    seeded_rollout(env, 3, 30)  # history must not leak through a seeded reset
    for x, y in zip(a, seeded_rollout(env, 7, 60), strict=True):
        np.testing.assert_array_equal(x, y)
    c = seeded_rollout(SRBTrackEnv(motion="walk"), 8, 60)
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_naming_it(walk_env, bad):
    walk_env.reset(seed=0)
    action = np.zeros(10)
    action[3] = bad
    with pytest.raises(ValueError, match=r"right_landing_dy\[3\]"):
        walk_env.step(action)


def test_out_of_range_action_is_clipped():
    env_a, env_b = SRBTrackEnv(motion="walk"), SRBTrackEnv(motion="walk")
    env_a.reset(seed=1)
    env_b.reset(seed=1)
    big = np.array([5.0, -5.0, 3.0, 0.2, 9.0, -9.0, 0.0, 2.0, -2.0, 0.5])
    obs_a = env_a.step(big)[0]
    obs_b = env_b.step(np.clip(big, -1, 1))[0]
    np.testing.assert_array_equal(obs_a, obs_b)


def _observations_into(env: SRBTrackEnv, actions: np.ndarray) -> list[np.ndarray]:
    rows = np.zeros((len(actions), OBS_DIM), np.float32)
    for action, row in zip(actions, rows, strict=True):
        env.step_into(action, row)
    return list(rows)


@pytest.mark.parametrize(("solver", "compiled"), [("osqp", False), ("box", False), ("box", True)])
def test_action_scale_multiplies_the_clipped_action(solver, compiled):
    """Half the action at twice the scale is the same control: the same trajectory, bit
    for bit, on the Python paths and the compiled one; the scaled offsets are larger."""
    rng = np.random.default_rng(4)
    actions = rng.uniform(-1, 1, (40, 10)).astype(np.float32)
    runs = {}
    for scale, factor in ((0.2, 1.0), (0.4, 0.5), (0.4, 1.0)):
        env = SRBTrackEnv(motion="walk", qp_solver=solver, action_scale=scale)
        env.reset(seed=2)
        if compiled:
            runs[scale, factor] = _observations_into(env, factor * actions)
        else:
            runs[scale, factor] = [env.step(factor * a)[0] for a in actions]
    for x, y in zip(runs[0.2, 1.0], runs[0.4, 0.5], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs[0.2, 1.0][-1], runs[0.4, 1.0][-1])


def test_capture_term_moves_the_swing_foot_along_the_push():
    """Pushed backward (-x) while walking (+x), the swing foot aims behind where eq. 1
    puts it with the capture term on; the body and the stance foot are untouched (a swing
    foot carries no force), until the swing foot lands."""
    pushes = {"force_n": 600.0, "duration_s": 0.2, "times_s": [0.0], "direction": [-1, 0, 0]}
    envs = [SRBTrackEnv(motion="walk", pushes=pushes, capture_gain=k) for k in (0.0, 1.0)]
    for env in envs:
        env.reset(seed=0, options={"reference_time_s": 0.0})
    lags_m = []
    for _ in range(60):  # to the end of the first swing after the push starts (< 1 s)
        for env in envs:
            env.step(np.zeros(10))
        plain, capture = (env.simulation.snapshot() for env in envs)
        assert np.array_equal(plain.contact, capture.contact)  # the clip's schedule
        swing = ~plain.contact
        if not swing.any():
            if lags_m:
                break
            continue
        np.testing.assert_array_equal(plain.com_pos_m, capture.com_pos_m)
        np.testing.assert_array_equal(plain.foot_pos_m[~swing], capture.foot_pos_m[~swing])
        lags_m.append(float(np.min(plain.foot_pos_m[swing, 0] - capture.foot_pos_m[swing, 0])))
    assert len(lags_m) >= 5, lags_m
    assert all(lag > 0 for lag in lags_m[1:]), lags_m
    assert lags_m[-1] > 0.05, lags_m  # (the velocity error is ~1 m/s by then)


@pytest.mark.parametrize(
    ("solver", "compiled"),
    [("osqp", False), ("box", False), ("box", True)],
    ids=["osqp", "box-python-step", "box-compiled-step"],
)
def test_bounded_normal_force_holds_and_binds(solver, compiled):
    """Under a 1000 N shove at the arm the contact QP presses a foot's points far beyond
    the body's weight; with ``max_normal_force_n`` every point's normal force stays within
    the bound (and inside its friction cone), with either solver and on the compiled step.
    (The bound caps each pyramid edge, so it is reached only without friction force.)"""
    pushes = {"force_n": 1000.0, "duration_s": 0.2, "times_s": [0.3], "direction": [1, 0, 0]}
    pushes["point_body_m"] = [0.0, -0.2, 0.25]
    largest = {}
    for limit in (None, 500.0):
        env = SRBTrackEnv(motion="walk", qp_solver=solver, pushes=pushes, max_normal_force_n=limit)
        env.reset(seed=0, options={"reference_time_s": 0.0})
        row = np.zeros(OBS_DIM, np.float32)
        normal = []
        for _ in range(36):  # 0.6 s
            if compiled:
                env.step_into(np.zeros(10, np.float32), row)
            else:
                env.step(np.zeros(10))
            forces = env.simulation.snapshot().contact_force_n.reshape(-1, 3)
            tangential = np.linalg.norm(forces[:, :2], axis=1)
            assert np.all(tangential <= env.friction_mu * forces[:, 2] + 1e-6)
            normal.append(forces[:, 2].max())
        largest[limit] = max(normal)
    assert largest[None] > 700.0, largest  # the shove needs more than the bound
    assert largest[500.0] <= 500.0 * (1 + 1e-3), largest  # (OSQP's tolerance)
    assert largest[500.0] > 0.7 * 500.0, largest  # the points still carry the body


def test_time_limit_truncates():
    env = SRBTrackEnv(motion="walk", episode_s=0.1)
    env.reset(seed=3)
    flags = [env.step(np.zeros(10))[2:4] for _ in range(6)]
    assert flags[-1] == (False, True)
    assert all(f == (False, False) for f in flags[:-1])


def _zero_action_survival_s(env, seed, max_steps=1200):
    """Seconds until termination (or ``max_steps``) under zero action."""
    env.reset(seed=seed)
    steps = 0
    while steps < max_steps:
        steps += 1
        _, _, terminated, truncated, _ = env.step(np.zeros(10))
        if terminated or truncated:
            break
    return steps / env.policy_hz


def test_zero_action_walk_survives(walk_env):
    survived = [_zero_action_survival_s(walk_env, seed) for seed in range(5)]
    assert min(survived) >= WALK_ZERO_ACTION_MIN_S, survived
    assert np.mean(survived) >= WALK_ZERO_ACTION_MEAN_S, survived


@pytest.mark.parametrize("mu", [1.0, 0.4])
def test_contact_forces_are_finite_and_inside_the_friction_cones(mu):
    env = SRBTrackEnv(motion="walk", friction_mu=mu, terrain={"kind": "slope", "angle_deg": 5.0})
    rng = np.random.default_rng(0)
    normal = env.terrain.normal(np.zeros(2))
    loaded = 0
    for seed in range(2):
        env.reset(seed=seed)
        for _ in range(90):
            _, _, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, 10))
            forces, active = info["contact_forces_n"], info["contact_active"]
            assert forces.shape == (4, 3)
            assert np.all(np.isfinite(forces))
            assert np.all(forces[~active] == 0.0)
            fn = forces @ normal
            ft = np.linalg.norm(forces - fn[:, None] * normal, axis=1)
            assert np.all(fn >= -1e-6)
            # The pyramid inscribed in the cone: |f_t| <= mu f_n (its edges lie on the cone).
            assert np.all(ft <= mu * fn + 1e-6 * (1 + fn))
            assert np.isfinite(info["qp_iterations"])
            assert isinstance(info["qp_status"], str)
            loaded += int(np.sum(fn > 1.0))
            if terminated or truncated:
                break
    assert loaded > 0


def test_push_in_flight_changes_momentum_by_its_impulse():
    # The DeepMimic run is in flight between reference times 0.167 s and 0.4 s.
    pushed, free = SRBTrackEnv(motion="run"), SRBTrackEnv(motion="run")
    for env in (pushed, free):
        env.reset(seed=0, options={"reference_time_s": 0.2})
    force = np.array([30.0, 300.0, -50.0])
    pushed.push(force, duration_s=1 / 60, point_body_m=[0.0, 0.0, 0.3])
    info_p = pushed.step(np.zeros(10))[4]
    info_f = free.step(np.zeros(10))[4]
    assert not info_p["contact_active"].any()
    assert not info_f["contact_active"].any()
    np.testing.assert_array_equal(info_p["push_force_n"], force)
    after_p, after_f = pushed.snapshot(), free.snapshot()
    lever = info_p["push_point_m"] - after_p.com_pos_m  # COM moved on 1/120 s since
    assert 0.25 < np.linalg.norm(lever) < 0.35  # the body point 0.3 m above the COM
    np.testing.assert_array_equal(info_f["push_force_n"], np.zeros(3))
    impulse = pushed.simulation.body_params.mass_kg * (after_p.lin_vel_mps - after_f.lin_vel_mps)
    np.testing.assert_allclose(impulse, force * 2 / 120, rtol=1e-9, atol=1e-12)
    assert not np.allclose(after_p.ang_vel_radps, after_f.ang_vel_radps)
    # The push has ended: the next step applies none.
    assert np.all(pushed.step(np.zeros(10))[4]["push_force_n"] == 0)


def test_push_schedule_starts_on_time_and_random_directions_follow_the_seed():
    config = {"force_n": 100.0, "duration_s": 0.1, "interval_s": 0.5}
    forces = []
    for _ in range(2):
        env = SRBTrackEnv(motion="walk", pushes=config)
        env.reset(seed=4)
        forces.append([env.step(np.zeros(10))[4]["push_force_n"] for _ in range(40)])
    a = np.array(forces[0])
    np.testing.assert_array_equal(a, np.array(forces[1]))
    on = np.flatnonzero(np.linalg.norm(a, axis=1) > 0)
    np.testing.assert_array_equal(on, np.arange(30, 36))  # 0.5 s at 60 Hz, 0.1 s long
    np.testing.assert_allclose(np.linalg.norm(a[on], axis=1), 100.0)
    assert np.all(a[on, 2] == 0)  # random directions are horizontal


@pytest.mark.parametrize(
    ("pushes", "match"),
    [
        ({"force": 10.0}, "valid keys"),
        ({"direction": "up"}, "random"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"times_s": [-1.0]}, "times_s"),
    ],
)
def test_bad_push_schedules_raise(pushes, match):
    with pytest.raises(ValueError, match=match):
        SRBTrackEnv(motion="walk", pushes=pushes)


def test_bad_manual_push_and_reset_options_raise(walk_env):
    walk_env.reset(seed=0)
    with pytest.raises(ValueError, match="force_n"):
        walk_env.push([np.nan, 0, 0], 0.1)
    with pytest.raises(ValueError, match="duration_s"):
        walk_env.push([1.0, 0, 0], -0.1)
    with pytest.raises(ValueError, match="reference_time_s"):
        walk_env.reset(seed=0, options={"phase": 1.0})


@pytest.mark.parametrize(("solver", "status"), [("osqp", "solved"), ("box", "converged")])
def test_standing_forces_carry_the_weight_inside_the_cones(solver, status):
    # Past its end the open CMU clip holds its last frame: standing in double stance.
    env = gym.make(
        "SRBTrack-v0", motion=str(CMU_BVH), clip={"loop": "open"}, qp_solver=solver
    ).unwrapped
    env.reset(seed=0, options={"reference_time_s": 1e3})
    body = env.simulation.body_params
    weight = body.mass_kg * body.gravity_mps2
    for _ in range(30):  # 0.5 s
        _, _, terminated, truncated, info = env.step(np.zeros(10))
        assert not terminated
        assert not truncated
    forces = info["contact_forces_n"]
    assert info["foot_contact"].all()
    assert info["qp_status"] == status
    assert info["qp_outcome"] == "solved"
    assert not info["qp_fallback"]
    assert abs(forces[:, 2].sum() / weight - 1.0) < 0.01
    tangential = np.linalg.norm(forces[:, :2], axis=1)
    assert np.all(tangential <= env.friction_mu * forces[:, 2] + 1e-6)


@pytest.mark.parametrize(
    ("tau", "lift_m", "factor"),
    [
        (1.19, 0.1, 0.5),  # right touch-down at 1.2 s is due, COM 0.1 m high: late
        (0.3, -0.15, 2.0),  # left foot swinging towards 0.567 s, COM 0.15 m low: early
        (0.3, 0.0, 1.0),  # on the reference: eq. 5 only, dv = 0
    ],
)
def test_contact_timing_scales_the_phase_rate(walk_env, tau, lift_m, factor):
    walk_env.reset(seed=0, options={"reference_time_s": tau})
    walk_env.simulation.body.position_m[2] += lift_m  # the live state, moved by hand
    info = walk_env.step(np.zeros(10))[4]
    assert info["phase_rate_scale"] == pytest.approx(factor)
    assert info["reference_time_s"] == pytest.approx(tau + factor / walk_env.policy_hz)


def test_ballistic_flight_lands_the_reference_where_the_body_comes_down():
    """Zero action from the jump's apex with the body 0.1 m below its reference: the body
    falls ballistically (no foot in stance), and with ``ballistic_flight`` the clock
    brings the reference's first touch-down to the step where the body has come down to
    the reference's height there; on the signed stride clock alone (early contacts
    doubled) the reference lands with the body still 8 cm below it."""
    gap_m = {}
    for ballistic in (False, True):
        params = {"signed_stride": True, "ballistic_flight": ballistic}
        env = SRBTrackEnv(motion="jump", phase_params=params)
        env.reset(seed=0, options={"reference_time_s": 1.0})
        env.simulation.body.position_m[2] -= 0.1  # the live state, moved by hand
        for _ in range(30):
            env.step(np.zeros(10))
            snap = env.snapshot()
            if snap.reference.contact.any():
                break
        assert snap.reference.contact.any()
        gap_m[ballistic] = snap.com_pos_m[2] - snap.reference.com_pos_m[2]
    assert abs(gap_m[True]) < 0.01
    assert gap_m[False] < -0.05


def test_stance_ahead_gain_hurries_only_a_standing_stance_the_body_is_ahead_in():
    """With ``stance_ahead_gain`` the signed stride rule's speed-up is that many times
    larger while every reference foot is planted and the body is ahead of its reference
    (the jump's standing stance); a body held back there, or one ahead in the walk's
    single stance, gets the rule as it is."""

    def rate(motion: str, tau: float, forward_mps: float, gain: float) -> float:
        clock = {"signed_stride": True, "stance_ahead_gain": gain}
        env = SRBTrackEnv(motion=motion, phase_params=clock)
        env.reset(seed=0, options={"reference_time_s": tau})
        reference = env.snapshot().reference
        heading = reference.rot[:2, 0] / np.linalg.norm(reference.rot[:2, 0])
        env.simulation.body.linear_velocity_mps[:2] += forward_mps * heading
        assert reference.contact.all() == (motion == "jump")
        return env.step(np.zeros(10))[4]["phase_rate_scale"]

    ahead = rate("jump", 1.7, 0.3, 1.0)
    assert ahead > 1.0
    assert rate("jump", 1.7, 0.3, 2.5) - 1.0 == pytest.approx(2.5 * (ahead - 1.0))
    assert rate("jump", 1.7, -0.3, 2.5) == rate("jump", 1.7, -0.3, 1.0) < 1.0
    assert rate("walk", 0.3, 0.3, 2.5) == rate("walk", 0.3, 0.3, 1.0) > 1.0
    with pytest.raises(ValueError, match=r"phase_params\.stance_ahead_gain must be finite"):
        SRBTrackEnv(motion="jump", phase_params={"stance_ahead_gain": -1.0})


def test_reference_anchor_keyword():
    with pytest.raises(
        ValueError, match=r"reference_anchor 'x': choose one of \('world', 'body', 'root'\)"
    ):
        SRBTrackEnv(motion="walk", reference_anchor="x")
    drift = np.array([0.3, 0.4])  # 0.5 m from the clip's path, put there by hand
    for anchor, pull_m in (("body", 0.0), ("body", 0.2), ("body", 2.0), ("world", 0.0)):
        env = SRBTrackEnv(motion="walk", reference_anchor=anchor, path_pull_m=pull_m)
        env.reset(seed=0)
        env.simulation.body.position_m[:2] += drift
        env.step(np.zeros(10))
        snap = env.snapshot()
        to_path = snap.reference.com_pos_m[:2] - snap.com_pos_m[:2]
        tracked = snap.tracking_com_pos_m[:2] - snap.com_pos_m[:2]
        if anchor == "world" or pull_m > np.linalg.norm(to_path):
            np.testing.assert_allclose(snap.tracking_com_pos_m, snap.reference.com_pos_m)
        else:  # the offset to the path, shortened to the pull's length
            np.testing.assert_allclose(tracked, pull_m * to_path / np.linalg.norm(to_path))
        # Flat ground: the reference height either way.
        assert snap.tracking_com_pos_m[2] == pytest.approx(snap.reference.com_pos_m[2])


@pytest.mark.parametrize("anchor", ["root", "world"])
def test_root_anchor_carries_the_reference_with_the_turned_body(anchor):
    """With the "root" anchor the reference is moved onto the SRB two clip frames back
    (yaw and x, y), so a body turned by hand is tracked where it now faces; with the
    world anchor the reference stays where the clip has it."""
    env = SRBTrackEnv(motion="walk", reference_anchor=anchor)
    env.reset(seed=0, options={"reference_time_s": 0.3})
    clip = env.snapshot().reference
    np.testing.assert_allclose(clip.com_pos_m, env.snapshot().com_pos_m, atol=1e-4)
    turn = yaw_matrix(0.6)
    body = env.simulation.body
    body.rotation[:] = turn @ body.rotation  # the live state, turned by hand
    body.position_m[:2] += 0.3
    for _ in range(6):  # past the two clip frames (4 policy steps) of the anchor's delay
        env.step(np.zeros(10))
    snap = env.snapshot()
    from_clip = (
        heading_rad(snap.reference.rot) - env.simulation.clock.at(snap.reference_time_s).yaw_rad
    )
    if anchor == "root":
        assert from_clip == pytest.approx(0.6, abs=0.05)
        assert np.linalg.norm(snap.tracking_com_pos_m[:2] - snap.com_pos_m[:2]) < 0.1
    else:
        assert from_clip == pytest.approx(0.0, abs=1e-12)
        np.testing.assert_allclose(snap.tracking_rot, snap.reference.rot)


def test_steer_lead_turns_the_body_towards_the_command():
    """With the root anchor and a lead, the reference leads the body towards a heading
    command and the PD law turns the body (zero action); without a lead it does not."""
    turned = {}
    for lead in (0.0, 25.0):
        env = SRBTrackEnv(motion="walk", reference_anchor="root", steer_lead_deg=lead)
        env.reset(seed=0, options={"reference_time_s": 0.3})
        start = heading_rad(env.snapshot().rot)
        env.set_command(start + np.pi / 2)
        for _ in range(45):  # 0.75 s
            env.step(np.zeros(10))
        turned[lead] = np.degrees(np.remainder(heading_rad(env.snapshot().rot) - start, 2 * np.pi))
    assert turned[25.0] > 30.0  # well on the way to 90 deg
    assert turned[0.0] < 10.0 or turned[0.0] > 350.0  # the clip's own heading changes only


@pytest.mark.parametrize("turn_sign", [1.0, -1.0])
def test_steer_inside_stance_leads_only_while_the_inside_foot_is_planted(turn_sign):
    """With ``steer_inside_stance`` the reference leads the body by the full 20 deg
    towards the command while the inside foot (left for a left turn) is planted and
    by no more than the clip's own yaw change otherwise; the body still turns."""
    env = SRBTrackEnv(
        motion="walk", reference_anchor="root", steer_lead_deg=20.0, steer_inside_stance=True
    )
    env.reset(seed=0, options={"reference_time_s": 0.3})
    start = heading_rad(env.snapshot().rot)
    env.set_command(start + turn_sign * np.pi / 2)
    inside = 0 if turn_sign > 0 else 1
    planted = []
    for _ in range(60):  # 1 s, zero action: a full stride
        env.step(np.zeros(10))
        snap = env.snapshot()
        lead_deg = turn_sign * np.degrees(
            wrap_angle(heading_rad(snap.reference.rot) - heading_rad(snap.rot))
        )
        is_planted = bool(env.simulation.feet.stance[inside])
        planted.append(is_planted)
        if is_planted:
            assert lead_deg > 15.0
        else:
            assert abs(lead_deg) < 5.0
    assert any(planted)
    assert not all(planted)
    turned_deg = turn_sign * np.degrees(wrap_angle(heading_rad(env.snapshot().rot) - start))
    assert turned_deg > 25.0  # 38-43 deg


def test_a_steer_gate_that_is_not_a_bool_is_a_type_error():
    with pytest.raises(TypeError, match="steer_inside_stance must be true or false, got 1"):
        SRBTrackEnv(
            motion="walk", reference_anchor="root", steer_lead_deg=20.0, steer_inside_stance=1
        )
    env = SRBTrackEnv(motion="walk", reference_anchor="root", steer_lead_deg=20.0)
    with pytest.raises(TypeError, match="steer_inside_stance must be true or false"):
        env.set_steering(20.0, "yes")


def test_a_phase_clock_set_at_run_time_steps_as_configured_and_a_reset_restores_it():
    """``set_phase_params`` (a controller's own clock in a transition) runs the same
    trajectory, bit for bit, as an env configured with that clock, off the compiled
    step; a reset goes back to the configured clock and the compiled step."""
    clock = {"signed_stride": True, "late_scale": 1.0, "early_scale": 1.0}
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (60, 10))
    runs = {}
    for name, kwargs in (("configured", {"phase_params": clock}), ("set", {}), ("eq5", {})):
        env = SRBTrackEnv(motion="walk", qp_solver="box", **kwargs)
        env.reset(seed=2)
        if name == "set":
            env.set_phase_params(clock)
            assert env.compiled_step() is None  # the Python step plays another clock
        runs[name] = [env.step(a)[0] for a in actions]
        runs[name].append(np.array([env.snapshot().reference_time_s]))
        if name == "set":
            env.reset(seed=2)
            assert not env.task.phase_params.signed_stride  # the configured eq. 5
            assert env.compiled_step() is not None
            with pytest.raises(ValueError, match=r"phase_params\.late_scale must be finite"):
                env.set_phase_params({"late_scale": 0.0})
            with pytest.raises(TypeError, match="phase_params must be None, a dict"):
                env.set_phase_params(1.0)
    for x, y in zip(runs["configured"], runs["set"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert runs["set"][-1][0] != runs["eq5"][-1][0]  # the clocks differ


def test_a_policy_step_rebound_to_new_values_steps_as_one_set_up_for_them():
    """In a blend the gains and the capture term change at every step and the clip does
    not: the box solver's compiled policy step is rebound to the new values
    (``PolicyStep.rebound``, its kernel and touch-down table kept) and steps bit for bit as
    one set up afresh for them (``_bind_policy_step()``, the path before)."""
    actions = np.random.default_rng(5).uniform(-1, 1, (40, 10))
    envs = [SRBTrackEnv(motion="walk", qp_solver="box") for _ in range(2)]
    for env in envs:
        env.reset(seed=4)
    for k, action in enumerate(actions):
        rows = []
        for fresh, env in enumerate(envs):
            env.set_gains(120.0 + 5 * k, 35.0 + k)
            env.set_capture_gain(0.02 * k)
            if fresh:
                env.simulation._bind_policy_step()  # set up afresh
            rows.append(env.step(action)[0])
        np.testing.assert_array_equal(rows[0], rows[1], err_msg=f"step {k}")


def test_a_capture_term_set_at_run_time_steps_as_configured_and_a_reset_restores_it():
    """``set_capture_gain`` (a controller's own capture term in a transition) runs the
    same trajectory, bit for bit, as an env configured with that gain, off the compiled
    step; a reset restores the configured term."""
    rng = np.random.default_rng(6)
    actions = rng.uniform(-1, 1, (60, 10))
    runs = {}
    for name, kwargs in (("configured", {"capture_gain": 1.0}), ("set", {}), ("none", {})):
        env = SRBTrackEnv(motion="walk", qp_solver="box", **kwargs)
        env.reset(seed=2)
        if name == "set":
            env.set_capture_gain(1.0)
            assert env.compiled_step() is None  # the Python step plays another term
        runs[name] = [env.step(a)[0] for a in actions]
        if name == "set":
            env.reset(seed=2)
            assert env.simulation.plays_configured_controller
            assert env.compiled_step() is not None
            with pytest.raises(ValueError, match="capture_gain must be finite and >= 0, got -1"):
                env.set_capture_gain(-1.0)
    for x, y in zip(runs["configured"], runs["set"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs["set"][-1], runs["none"][-1])  # the term moves the feet
    weightless = SRBTrackEnv(motion="walk", gravity_mps2=0.0)
    weightless.reset(seed=0)
    with pytest.raises(ValueError, match="capture_gain needs gravity"):
        weightless.set_capture_gain(0.5)


def test_a_takeoff_yaw_rule_set_at_run_time_steps_as_configured_and_a_reset_restores_it():
    """``set_takeoff_yaw_gain`` (a controller's own take-off yaw rule in a transition)
    runs the same trajectory, bit for bit, as an env configured with that c, and a reset
    restores the configured c."""
    actions = np.random.default_rng(7).uniform(-1, 1, (60, 10))
    runs = {}
    for name, kwargs in (("configured", {"takeoff_yaw_gain": 2.0}), ("set", {}), ("none", {})):
        env = SRBTrackEnv(motion="run", reference_anchor="root", qp_solver="box", **kwargs)
        env.reset(seed=2)
        if name == "set":
            env.set_takeoff_yaw_gain(2.0)
            assert not env.simulation.plays_configured_controller
        runs[name] = [env.step(a)[0] for a in actions]
        if name == "set":
            env.reset(seed=2)
            assert env.simulation.plays_configured_controller
            with pytest.raises(ValueError, match="takeoff_yaw_gain must be finite and >= 0"):
                env.set_takeoff_yaw_gain(-1.0)
            with pytest.raises(TypeError, match="takeoff_yaw_gain must be a number"):
                env.set_takeoff_yaw_gain("2")
    for x, y in zip(runs["configured"], runs["set"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs["set"][-1], runs["none"][-1])  # the rule turns the body


@pytest.mark.parametrize(
    ("solver", "base", "given", "set_at_run_time"),
    [
        ("box", {}, {"max_normal_force_n": 300.0, "qp_yaw_weight": 0.2},
         lambda env: env.set_contact_limits(300.0, 0.2)),
        ("osqp", {}, {"max_normal_force_n": 300.0, "qp_yaw_weight": 0.2},
         lambda env: env.set_contact_limits(300.0, 0.2)),
        ("box", {"reference_anchor": "body"}, {"path_pull_m": 0.1},
         lambda env: env.set_path_pull(0.1)),
    ],
)  # fmt: skip
def test_contact_limits_and_path_pull_set_at_run_time_step_as_configured(
    solver, base, given, set_at_run_time
):
    """``set_contact_limits`` and ``set_path_pull`` (a controller's own in a transition)
    run the same trajectory, bit for bit, as an env configured with them, off the
    compiled step; a reset restores the configured ones."""
    actions = np.random.default_rng(8).uniform(-1, 1, (60, 10))
    runs = {}
    for name, kwargs in (("configured", {**base, **given}), ("set", base), ("none", base)):
        env = SRBTrackEnv(motion="walk", qp_solver=solver, **kwargs)
        env.reset(seed=2)
        if name == "set":
            set_at_run_time(env)
            assert not env.simulation.plays_configured_controller
        runs[name] = [env.step(a)[0] for a in actions]
        if name == "set":
            env.reset(seed=2)
            assert env.simulation.plays_configured_controller
            runs["reset"] = [env.step(a)[0] for a in actions]
    for x, y in zip(runs["configured"], runs["set"], strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(runs["none"], runs["reset"], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(runs["set"][-1], runs["none"][-1])  # the setting matters


def test_contact_limits_and_path_pull_refuse_bad_values():
    env = SRBTrackEnv(motion="walk")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="max_normal_force_n must be None or a number > 0"):
        env.set_contact_limits(-1.0, 1.0)
    with pytest.raises(ValueError, match="yaw_weight must be finite and > 0, got 0"):
        env.set_contact_limits(None, 0.0)
    with pytest.raises(ValueError, match=r"path_pull_m 0\.2 needs reference_anchor 'body'"):
        env.set_path_pull(0.2)
    assert env.simulation.plays_configured_controller  # nothing was changed


def test_takeoff_yaw_rate_aims_at_the_reference_heading_at_the_next_touchdown():
    # gain 0: the reference's rate; gain 1: the rate that closes the error by touch-down
    assert takeoff_yaw_rate(0.3, 0.0, 0.2, 0.4, 0.0) == 0.3
    assert takeoff_yaw_rate(0.3, 0.0, 0.2, 0.4, 1.0) == pytest.approx(0.5)
    assert takeoff_yaw_rate(0.3, 0.0, 0.2, 0.4, 0.5) == pytest.approx(0.4)
    # the error is wrapped: 3.0 rad to -3.0 rad is 0.28 rad the short way round
    assert takeoff_yaw_rate(0.0, 3.0, -3.0, 1.0, 1.0) == pytest.approx(2 * np.pi - 6.0)
    # a touch-down too near, or none ahead: the reference's rate
    assert takeoff_yaw_rate(0.3, 0.0, 0.2, 0.01, 1.0) == 0.3
    assert takeoff_yaw_rate(0.3, 0.0, 0.2, np.inf, 1.0) == 0.3


def test_the_takeoff_yaw_rule_lands_the_run_nearer_its_reference_heading():
    """Zero action, the root-anchored run: the body's heading at each touch-down lies
    nearer the reference's with the rule (1.5 deg mean against 2.1 without)."""
    errors = {}
    for gain in (0.0, 1.0):
        env = SRBTrackEnv(motion="run", reference_anchor="root", takeoff_yaw_gain=gain)
        at_touchdown = []
        for seed in range(2):
            env.reset(seed=seed)
            stance = env.snapshot().contact.copy()
            for _ in range(120):  # 2 s
                env.step(np.zeros(env.action_space.shape[0]))
                snap = env.snapshot()
                if (snap.contact & ~stance).any():
                    at_touchdown.append(
                        abs(wrap_angle(heading_rad(snap.rot) - snap.reference.yaw_rad))
                    )
                stance = snap.contact.copy()
        errors[gain] = np.mean(at_touchdown)
    assert errors[1.0] < 0.8 * errors[0.0], np.degrees([errors[0.0], errors[1.0]])
    with pytest.raises(ValueError, match="takeoff_yaw_gain"):
        SRBTrackEnv(motion="run", takeoff_yaw_gain=-1.0)


def test_a_stiffer_yaw_row_turns_the_body_faster_and_set_gains_keeps_it_apart():
    turned = {}
    for kp_yaw in (None, 300.0):
        env = SRBTrackEnv(
            motion="walk", reference_anchor="root", steer_lead_deg=20.0, kp_yaw=kp_yaw
        )
        env.reset(seed=0, options={"reference_time_s": 0.3})
        start = heading_rad(env.snapshot().rot)
        env.set_command(start + np.pi / 2)
        for _ in range(30):  # 0.5 s, zero action
            env.step(np.zeros(10))
        turned[kp_yaw] = np.degrees(heading_rad(env.snapshot().rot) - start)
    assert turned[300.0] > 2 * turned[None], turned  # 70 deg against 25 in 0.5 s
    sim = env.simulation
    assert sim.plays_configured_controller
    sim.set_gains(120.0, 35.0)  # a controller without yaw gains: its kp, kd on every row
    assert not sim.plays_configured_controller
    sim.set_gains(120.0, 35.0, 300.0, 35.0)
    assert sim.plays_configured_controller
    with pytest.raises(ValueError, match="kd_yaw must be finite and >= 0, got -2"):
        sim.set_gains(120.0, 35.0, 300.0, -2.0)
