"""Episode randomisation: drawn ranges per level, determinism, options, errors, the
terrain-only reconfiguration, the rollout file's record, and the training curriculum."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from srb_env.envs import SRBTrackEnv
from srb_env.rollout_file import load_rollout
from srb_env.task.push import PUSH_POINTS_M
from srb_env.task.randomize import (
    NOISE_ANGULAR_VELOCITY_RADPS,
    NOISE_LINEAR_VELOCITY_MPS,
    NOISE_ROTATION_RAD,
    TERRAIN_KINDS,
    EpisodeRandomization,
    sample_episode,
    scaled_range,
)
from srb_env.terrain import make_terrain
from srb_env.wrappers import RolloutRecorder
from trainers.callbacks import CurriculumLevel
from trainers.cli import train_main
from trainers.config import ConfigError, CurriculumConfig, TrainConfig, config_from_dict
from trainers.envs import make_training_env

ZERO = np.zeros(10, dtype=np.float32)


def _inside(value: float, pair: tuple[float, float], level: float) -> bool:
    low, high = sorted(scaled_range(pair, level))
    return low - 1e-12 <= value <= high + 1e-12


@pytest.mark.parametrize("level", [0.0, 0.3, 1.0])
def test_draws_stay_in_the_ranges_scaled_by_the_level(level):
    spec = EpisodeRandomization(level=level)
    terrain, pushes = spec.terrain, spec.pushes
    rng = np.random.default_rng(1)
    kinds = []
    for _ in range(300):
        start = rng.uniform(-1, 1, 2)
        sample = sample_episode(spec, rng, start)
        t = dict(sample.terrain)
        kinds.append(t["kind"])
        if t["kind"] == "heightfield":
            assert _inside(t["amplitude_m"], terrain.amplitude_m, level)
            assert t["feature_size_m"] in terrain.feature_sizes_m
            assert terrain.first_seed <= t["seed"] < terrain.first_seed + terrain.seeds
            assert t["flat_center_xy"] == pytest.approx(start)  # level at the start
        elif t["kind"] == "slope":
            assert _inside(abs(t["angle_deg"]), terrain.slope_deg, level)
        elif t["kind"] == "stairs":
            assert _inside(abs(t["rise_m"]), terrain.rise_m, level)
            assert _inside(t["run_m"], terrain.run_m, level)
            assert _inside(t["start_m"] - start[0], terrain.stairs_ahead_m, level)
        make_terrain(**t)  # every draw is a valid terrain
        schedule = sample.pushes
        assert _inside(schedule.force_n, pushes.force_n, level)
        assert _inside(schedule.duration_s, pushes.duration_s, level)
        assert _inside(schedule.interval_s, pushes.interval_s, level)
        assert schedule.direction == "random"
        assert schedule.point_body_m == PUSH_POINTS_M[sample.push_point]
        assert _inside(sample.reset_noise, spec.reset_noise, level)
        units = np.array(
            [NOISE_ROTATION_RAD, NOISE_LINEAR_VELOCITY_MPS, NOISE_ANGULAR_VELOCITY_RADPS]
        )
        assert np.all(np.abs(np.array(sample.perturbation[:3])) <= sample.reset_noise * units)
        assert sample.perturbation.position_m == (0.0, 0.0, 0.0)  # no reset_shift_m asked
        json.dumps(sample.to_dict())  # JSON values for info and the rollout file
    # Equal weights: every kind drawn, about a quarter each.
    counts = [kinds.count(k) for k in TERRAIN_KINDS]
    assert min(counts) > 40, counts


def test_level_zero_is_the_easy_end_and_weights_choose_the_kinds():
    spec = EpisodeRandomization(
        level=0.0, terrain={"weights": {"slope": 1.0, "flat": 0.0}}, reset_noise=[0.0, 0.5]
    )
    rng = np.random.default_rng(0)
    for _ in range(20):
        sample = sample_episode(spec, rng, np.zeros(2))
        assert sample.terrain == {"kind": "slope", "angle_deg": pytest.approx(0.0)}
        assert sample.pushes.force_n == 0.0
        assert sample.pushes.interval_s == 3.0
        assert sample.reset_noise == 0.0


def _episodes(env: SRBTrackEnv, seed: int, count: int) -> list[tuple[dict, np.ndarray]]:
    out = []
    obs, info = env.reset(seed=seed)
    out.append((info["randomization"], obs))
    for _ in range(count - 1):
        obs, info = env.reset()
        out.append((info["randomization"], obs))
    return out


def test_same_seed_same_episodes_and_the_draw_is_applied():
    spec = {"terrain": {"seeds": 3}}
    first = _episodes(SRBTrackEnv(randomize=spec), 5, 6)
    env = SRBTrackEnv(randomize=spec)
    second = _episodes(env, 5, 6)
    for (draw_a, obs_a), (draw_b, obs_b) in zip(first, second, strict=True):
        assert draw_a == draw_b
        np.testing.assert_array_equal(obs_a, obs_b)
    assert _episodes(env, 6, 1)[0][0] != first[0][0]
    # The last draw is in force: terrain, pushes, and the perturbed start state.
    draw = env.randomization
    assert env.config()["terrain"] == make_terrain(**draw["terrain"]).config()
    assert env.pushes.to_dict() == draw["pushes"]
    snap = env.snapshot()
    change = draw["perturbation"]
    np.testing.assert_allclose(
        snap.lin_vel_mps - snap.reference.com_vel_mps, change["linear_velocity_mps"], atol=1e-12
    )


def test_a_reset_shift_starts_the_com_off_its_feet_and_leaves_the_other_draws_alone():
    plain = {"terrain": {"seeds": 3}, "reset_noise": [0.0, 1.0]}
    shifted = {**plain, "reset_shift_m": [0.1, 0.3]}
    for seed in range(50):
        a = sample_episode(EpisodeRandomization(**plain), np.random.default_rng(seed), np.zeros(2))
        b = sample_episode(
            EpisodeRandomization(**shifted), np.random.default_rng(seed), np.zeros(2)
        )
        assert (a.terrain, a.pushes, a.reset_noise) == (b.terrain, b.pushes, b.reset_noise)
        np.testing.assert_array_equal(np.array(a.perturbation[:3]), np.array(b.perturbation[:3]))
        shift = np.asarray(b.perturbation.position_m)
        assert shift[2] == 0.0
        assert 0 < np.abs(shift[:2]).max() <= 0.3
    env = SRBTrackEnv(randomize={"terrain": None, "pushes": None, "reset_shift_m": [0.2, 0.2]})
    env.reset(seed=1)
    snap, shift = env.snapshot(), env.randomization["perturbation"]["position_m"]
    assert 0 < np.abs(shift[:2]).max() <= 0.2
    # The COM is moved, the feet stay where the reference has them.
    np.testing.assert_allclose(snap.com_pos_m - snap.reference.com_pos_m, shift, atol=1e-12)
    np.testing.assert_allclose(snap.foot_pos_m, snap.reference.foot_pos_m, atol=1e-12)
    with pytest.raises(ValueError, match=r"randomize.reset_shift_m must be \[easiest, hardest\]"):
        EpisodeRandomization(reset_shift_m=[0.0, 0.8])


@pytest.mark.parametrize("kind", ["heightfield", "stairs"])
def test_drawn_terrains_start_level_under_the_feet_and_step(kind):
    env = SRBTrackEnv(randomize={"terrain": {"weights": {kind: 1.0}}, "reset_noise": [0, 0]})
    env.reset(seed=0)
    for _ in range(4):
        env.reset()
        feet = env.snapshot().foot_pos_m
        np.testing.assert_allclose(env.terrain.height_m(feet[:, :2]), 0.0, atol=1e-9)
        np.testing.assert_allclose(feet[:, 2], 0.0, atol=1e-9)
        for _ in range(5):
            env.step(ZERO)


def test_a_terrain_change_alone_gives_the_trajectory_of_a_fresh_env():
    rough = {"kind": "heightfield", "amplitude_m": 0.4, "seed": 3, "flat_radius_m": 0.0}
    reused = SRBTrackEnv(terrain="flat")
    reused.reset(seed=1)
    reused.step(ZERO)
    reused.reset(seed=2, options={"terrain": rough})
    fresh = SRBTrackEnv(terrain=rough)
    fresh.reset(seed=2)
    for _ in range(30):
        a, *_ = reused.step(ZERO)
        b, *_ = fresh.step(ZERO)
        np.testing.assert_array_equal(a, b)


def test_options_round_trip_and_the_level_alone_changes():
    env = SRBTrackEnv()
    _, info = env.reset(seed=0)
    assert "randomization" not in info
    assert env.randomization is None
    spec = {"level": 0.25, "terrain": None, "pushes": {"force_n": [100, 300]}}
    _, info = env.reset(seed=0, options={"randomize": spec})
    assert info["randomization"]["level"] == 0.25
    assert env.randomize == EpisodeRandomization.from_config(spec)
    rebuilt = SRBTrackEnv(**env.config())
    assert rebuilt.config() == env.config()
    assert EpisodeRandomization.from_config(env.randomize.to_dict()) == env.randomize
    _, info = env.reset(options={"randomize_level": 0.75})
    assert info["randomization"]["level"] == 0.75
    assert env.randomize.pushes.force_n == (100.0, 300.0)  # the rest stays
    env.set_randomize_level(0.5)
    assert env.randomize.level == 0.5
    assert env.reset()[1]["randomization"]["level"] == 0.5
    env.reset(options={"randomize": None})
    assert env.randomization is None
    with pytest.raises(ValueError, match="randomize_level: the env has no randomize"):
        env.reset(options={"randomize_level": 0.5})
    with pytest.raises(AttributeError, match="reset"):
        env.randomize = {}


@pytest.mark.parametrize(
    ("spec", "named"),
    [
        ({"level": 1.5}, r"randomize\.level"),
        ({"speed": 1}, r"randomize: unknown key\(s\) \['speed'\]"),
        ({"reset_noise": [0, 5]}, r"randomize\.reset_noise"),
        ({"terrain": {"amplitude_m": [0, 9]}}, r"randomize\.terrain\.amplitude_m"),
        ({"terrain": {"weights": {"lava": 1}}}, r"randomize\.terrain\.weights.*lava"),
        ({"terrain": {"weights": {"flat": 0}}}, r"randomize\.terrain\.weights"),
        ({"terrain": {"feature_sizes_m": [0.1]}}, r"randomize\.terrain\.feature_sizes_m"),
        ({"terrain": {"rise_m": [0.0, 0.2]}}, r"randomize\.terrain\.rise_m"),
        ({"terrain": {"seeds": 0}}, r"randomize\.terrain\.seeds"),
        ({"terrain": {"slope_deg": 25}}, r"randomize\.terrain\.slope_deg"),
        ({"pushes": {"points": ["foot"]}}, r"randomize\.pushes\.points"),
        ({"pushes": {"duration_s": [0, 0.2]}}, r"randomize\.pushes\.duration_s"),
        ({"pushes": {"wind": 1}}, r"randomize\.pushes: unknown key"),
    ],
)
def test_bad_specs_name_the_field(spec, named):
    with pytest.raises(ValueError, match=named):
        SRBTrackEnv(randomize=spec)


def test_the_rollout_file_records_the_draw(tmp_path):
    env = RolloutRecorder(SRBTrackEnv(randomize={"terrain": {"weights": {"stairs": 1}}}), "zero")
    _, info = env.reset(seed=4)
    for _ in range(3):
        env.step(ZERO)
    rollout = load_rollout(env.save(tmp_path / "r.npz"))
    assert rollout.meta["randomization"] == json.loads(json.dumps(info["randomization"]))
    assert rollout.terrain_config == env.unwrapped.config()["terrain"]
    assert rollout.terrain_config["kind"] == "stairs"


# ---------------------------------------------------------------------------- curriculum


def test_the_level_rises_on_full_windows_that_survive():
    state = CurriculumLevel(CurriculumConfig(window_episodes=4, survival=0.75, level_step=0.4), 0)
    rises = [state.record(s) for s in [True, True, False, True]]
    assert rises == [False, False, False, True]
    assert state.level == 0.4
    assert state.survival is None  # a fresh window at the new level
    assert not any(state.record(s) for s in [True, False, False, True])  # 0.5 < 0.75
    assert state.level == 0.4
    assert [state.record(True) for _ in range(2)] == [False, True]  # 3 of the last 4
    assert state.level == pytest.approx(0.8)
    assert [state.record(True) for _ in range(4)][-1]
    assert state.level == 1.0
    assert not any(state.record(True) for _ in range(8))
    assert state.level == 1.0


def test_curriculum_config_errors_name_the_field():
    randomized = {"randomize": {}}
    cases = [
        ({"window_episodes": 0}, "curriculum.window_episodes"),
        ({"survival": 1.5}, "curriculum.survival"),
        ({"level_step": 0}, "curriculum.level_step"),
        ({"start_level": -1}, "curriculum.start_level"),
        ({"survival": "high"}, "curriculum.survival"),
    ]
    for fields, named in cases:
        with pytest.raises(ConfigError, match=named):
            TrainConfig(env_kwargs=randomized, curriculum=CurriculumConfig(enabled=True, **fields))
    with pytest.raises(ConfigError, match=r"env_kwargs\.randomize"):
        TrainConfig(curriculum=CurriculumConfig(enabled=True))
    with pytest.raises(ConfigError, match=r"curriculum\.speed"):
        config_from_dict({"curriculum": {"speed": 1}}, "x.toml")
    loaded = config_from_dict(
        {"env_kwargs": randomized, "curriculum": {"enabled": True, "survival": 0.5}}, "x.toml"
    )
    assert loaded.curriculum.survival == 0.5
    assert config_from_dict(loaded.to_dict(), "config.json") == loaded


def test_the_level_reaches_the_batched_training_envs():
    config = TrainConfig(n_envs=2, n_workers=1, env_kwargs={"randomize": {"level": 0.0}})
    venv = make_training_env(config)
    try:
        venv.env_method("set_randomize_level", 0.6)  # what the curriculum calls
        assert [spec.level for spec in venv.get_attr("randomize")] == [0.6, 0.6]
        venv.reset()
        assert [info["randomization"]["level"] for info in venv.reset_infos] == [0.6, 0.6]
    finally:
        venv.close()


def test_a_short_run_raises_the_level_and_logs_it(tmp_path):
    out = tmp_path / "run"
    kwargs = {"episode_s": 0.2, "randomize": {"level": 0.0, "terrain": None, "pushes": None}}
    args = ["--env", "SRBTrack-Walk-v0", "--n-envs", "2", "--vec-env", "dummy"]
    args += ["--samples-per-update", "256", "--batch-size", "128", "--total-steps", "512"]
    args += ["--eval-every", "512", "--eval-episodes", "1", "--eval-episode-s", "0.5"]
    args += ["--env-kwargs", json.dumps(kwargs), "--curriculum", "--curriculum-survival", "0"]
    args += ["--curriculum-window-episodes", "2", "--curriculum-level-step", "0.25"]
    assert train_main([*args, "--out", str(out)]) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["curriculum"]["enabled"]
    assert saved["curriculum"]["level_step"] == 0.25
    rows = list(csv.DictReader((out / "eval.csv").open()))
    assert float(rows[-1]["curriculum_level"]) == 1.0  # 0.2 s episodes: ~40 ended
