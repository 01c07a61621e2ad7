"""``srb-eval`` and ``srb-rollout`` with the built-in zero policy; policy lookup errors."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from srb_env.rollout_file import load_rollout
from trainers.cli import eval_main, robustness_main, rollout_main
from trainers.policy import Policy


def test_eval_writes_consistent_reports(tmp_path, capsys):
    assert eval_main(["zero", "--episodes", "2", "--episode-s", "1", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| episodes | survival |" in out
    rows = list(csv.DictReader((tmp_path / "episodes.csv").open()))
    assert [r["seed"] for r in rows] == ["0", "1"]
    for row in rows:
        duration = float(row["duration_s"])
        assert 0 < duration <= 1.0 + 1e-9
        assert (row["survived"] == "True") == (duration == pytest.approx(1.0))
        assert float(row["com_error_cm"]) >= 0
    assert "## Episodes" in (tmp_path / "report.md").read_text()


def test_eval_is_deterministic_under_a_seed(tmp_path):
    for name in ("a", "b"):
        eval_main(
            [
                "zero",
                "--episodes",
                "1",
                "--episode-s",
                "1",
                "--seed",
                "7",
                "--out",
                str(tmp_path / name),
            ]
        )
    assert (tmp_path / "a" / "episodes.csv").read_text() == (
        tmp_path / "b" / "episodes.csv"
    ).read_text()


def test_rollout_saves_a_loadable_file(tmp_path, capsys):
    path = tmp_path / "r.npz"
    assert rollout_main(["zero", "--seconds", "0.5", "-o", str(path)]) == 0
    rollout = load_rollout(path)
    assert rollout.num_steps == 30
    assert rollout.meta["policy"] == "zero"
    assert "30 steps" in capsys.readouterr().out


def test_unknown_policy_and_env_are_named(tmp_path, capsys):
    with pytest.raises(FileNotFoundError, match=r"policy 'nope'.*shipped policies"):
        Policy.load("nope")
    assert eval_main(["nope", "--out", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err
    assert rollout_main(["zero", "--env", "NoSuch-v0", "-o", str(tmp_path / "r.npz")]) == 2
    assert "NoSuch-v0" in capsys.readouterr().err
    assert not (tmp_path / "r.npz").exists()


def test_rollout_video(tmp_path):
    video = tmp_path / "r.gif"
    assert (
        rollout_main(
            ["zero", "--seconds", "0.2", "-o", str(tmp_path / "r.npz"), "--video", str(video)]
        )
        == 0
    )
    assert video.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert (
        rollout_main(["zero", "-o", str(tmp_path / "s.npz"), "--video", str(tmp_path / "v.avi")])
        == 2
    )
    assert not (tmp_path / "s.npz").exists()


def test_numpy_actor_matches_sb3_predict():
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    import srb_env  # noqa: F401

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("SRBTrack-Walk-v0")]), norm_reward=False)
    model = PPO("MlpPolicy", venv, device="cpu", policy_kwargs={"activation_fn": torch.nn.Tanh})
    rng = np.random.default_rng(0)
    venv.obs_rms.mean = rng.normal(size=31)
    venv.obs_rms.var = rng.uniform(0.5, 2, size=31)
    with torch.no_grad():  # large weights so that some actions hit the clip
        model.policy.action_net.weight.mul_(30)
    policy = Policy.from_model(model, venv)
    for _ in range(20):
        obs = rng.normal(size=31).astype(np.float32) * 3
        expected, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        np.testing.assert_allclose(policy(obs, 10), expected, atol=1e-5)


def test_inputs_constant_in_training_do_not_move_the_action():
    import numpy as np

    from srb_env.task.observation import OBS_NAMES

    policy = Policy.load("walk")  # trained on flat ground: the terrain samples were 0
    ahead = [i for i, name in enumerate(OBS_NAMES) if name.startswith("terrain_ahead")]
    obs = policy.normalizer.mean.astype(np.float32)  # the training mean
    bumpy = obs.copy()
    bumpy[ahead] = [0.05, -0.3, 0.2, 1.0]
    np.testing.assert_array_equal(policy(bumpy, 10), policy(obs, 10))
    tilted = obs.copy()
    tilted[OBS_NAMES.index("com_height")] += 0.05  # an input that varied: it acts
    assert not np.array_equal(policy(tilted, 10), policy(obs, 10))


def test_policies_run_on_their_training_env_by_default(tmp_path):
    policy = Policy("p", trained_on=("SRBTrack-Run-v0", {"reference_anchor": "body"}))
    assert policy.env_for(None, {"episode_s": 2}) == (
        "SRBTrack-Run-v0",
        {"reference_anchor": "body", "episode_s": 2},
    )
    # Another env: the training keywords do not follow.
    assert policy.env_for("SRBTrack-Walk-v0", {}) == ("SRBTrack-Walk-v0", {})
    assert Policy.load("zero").env_for(None, {}) == ("SRBTrack-Walk-v0", {})
    assert Policy.load("walk").trained_on == ("SRBTrack-Walk-v0", {})


def test_rollout_name_not_ending_in_npz_is_refused_before_the_work(tmp_path, capsys):
    for name in ("r.NPZ", "r.rollout", "r"):
        assert rollout_main(["zero", "--seconds", "0.2", "-o", str(tmp_path / name)]) == 2
        assert "must end in .npz" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # no empty file, no hidden one


def test_unwritable_outputs_are_refused_before_the_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert eval_main(["zero", "--episodes", "1", "--out", str(blocker / "e")]) == 2
    assert "--out" in capsys.readouterr().err
    assert rollout_main(["zero", "-o", str(blocker / "r.npz")]) == 2
    assert "-o" in capsys.readouterr().err
    video = ["--video", str(blocker / "v.gif")]
    assert rollout_main(["zero", "-o", str(tmp_path / "r.npz"), *video]) == 2
    assert "--video" in capsys.readouterr().err
    assert robustness_main(["zero", "--episodes", "1", "--out", str(blocker / "x")]) == 2
    assert "cannot write there" in capsys.readouterr().err


def test_robustness_refuses_zero_episodes(tmp_path, capsys):
    assert robustness_main(["zero", "--episodes", "0", "--out", str(tmp_path)]) == 2
    assert "--episodes 0 must be >= 1" in capsys.readouterr().err
    assert not (tmp_path / "robustness.md").exists()


def test_qp_fallbacks_are_counted_per_episode_and_reach_training():
    import dataclasses

    import gymnasium as gym

    from srb_env.sim.contact_qp import ContactQp
    from trainers.config import TrainConfig
    from trainers.envs import make_training_env
    from trainers.episodes import run_episode

    env = gym.make("SRBTrack-Walk-v0", episode_s=0.5)
    base = env.unwrapped
    sim = base.simulation
    capped = dataclasses.replace(sim.srb.qp.settings, max_iter=1, check_termination=1)
    sim.srb.qp = ContactQp(sim.body_params, capped)  # one ADMM iteration: fallbacks
    stats = run_episode(env, Policy.load("zero"), seed=0)
    assert 0 < stats.qp_fallbacks <= round(stats.duration_s * base.policy_hz)
    env.close()
    config = TrainConfig(n_envs=2, n_workers=2, vec_env="batched", seed=0)
    venv = make_training_env(config.replace(**{"ppo.samples_per_update": 1024}))
    try:
        venv.reset()
        _, _, _, infos = venv.step(np.zeros((2, 10), dtype=np.float32))
        assert all("qp_fallback" in info for info in infos)  # not dropped by the workers
    finally:
        venv.close()


def test_heading_plans_are_validated_and_drive_the_command(tmp_path):
    from srb_env.spatial import heading_rad
    from trainers.rollout import PlanSegment, load_plan, record_rollout

    good = tmp_path / "plan.toml"
    good.write_text(
        "[[segment]]\nheading_deg = 0\nduration_s = 0.5\n"
        "[[segment]]\nheading_deg = 90\nduration_s = 0.5\n"
    )
    plan = load_plan(good)
    assert plan == [PlanSegment(0.0, 0.5), PlanSegment(90.0, 0.5)]
    for text, match in [
        ("[[segment]]\nheading_deg = 0\n", "needs duration_s"),
        ("[[segment]]\nheading_deg = 0\nduration_s = -1\n", "duration_s must be > 0"),
        ("[x]\n", "segment"),
        ("not toml [", "not a readable TOML"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_plan(bad)
    kwargs = {"reference_anchor": "root"}
    env, _ = record_rollout(Policy.load("zero"), "SRBTrack-Walk-v0", kwargs, 5.0, 0, plan=plan)
    rollout = env.rollout()
    assert rollout.num_steps == 60  # the plan's 1 s, not the 5 s asked
    start = heading_rad(rollout.rot[0])
    commanded = env.unwrapped.task.heading_command_rad
    assert commanded == pytest.approx(start + np.pi / 2, abs=0.1)  # the second segment's
