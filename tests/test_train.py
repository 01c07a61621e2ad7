"""``srb-train``: a short run end to end, resume after kill -9, config and flag errors."""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from trainers.checkpoints import latest_checkpoint
from trainers.config import ConfigError, PpoConfig, TrainConfig, load_config_file
from trainers.envs import make_training_env
from trainers.policy import POLICY_DIR, Policy, resolve_policy
from trainers.train import main, new_model, start_from_policy

#: The walk with short evaluations: a real run, small enough for the default suite.
ENV = "SRBTrack-Walk-v0"
SHORT = ["--env", ENV, "--n-envs", "2", "--vec-env", "dummy", "--samples-per-update", "512"]
SHORT += ["--batch-size", "128", "--eval-episodes", "2", "--eval-episode-s", "1"]


def _trained_steps(run_dir) -> int:
    return PPO.load(run_dir / "model.zip", device="cpu").num_timesteps


def test_short_run_writes_a_loadable_model_and_its_config(tmp_path):
    out = tmp_path / "run"
    args = ["--total-steps", "1024", "--checkpoint-every", "512", "--eval-every", "512"]
    assert main([*SHORT, *args, "--out", str(out)]) == 0
    assert _trained_steps(out) == 1024
    saved = json.loads((out / "config.json").read_text())
    assert saved["env_id"] == ENV and saved["ppo"]["samples_per_update"] == 512
    assert saved["ppo"]["gamma"] == 0.995  # the supplement's default
    assert (out / "vecnormalize.pkl").is_file() and any((out / "tb").iterdir())
    assert latest_checkpoint(out).steps == 1024
    rows = list(csv.DictReader((out / "eval.csv").open()))
    assert [int(r["samples"]) for r in rows] == [512, 1024]
    assert 0 < float(rows[0]["wall_s"]) < float(rows[1]["wall_s"])
    assert all(0 <= float(r["survival"]) <= 1 for r in rows)


def test_resume_continues_the_step_count(tmp_path):
    out = tmp_path / "run"
    main([*SHORT, "--total-steps", "512", "--out", str(out)])
    assert main(["--out", str(out), "--resume", "--total-steps", "1536"]) == 0
    assert _trained_steps(out) == 1536
    assert json.loads((out / "config.json").read_text())["total_steps"] == 1536


@pytest.mark.slow  # a training subprocess; test_resume_continues_the_step_count stays fast
def test_resume_after_kill_9(tmp_path):
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "trainers.train",
        *SHORT,
        "--total-steps",
        "1000000",
        "--checkpoint-every",
        "512",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    try:
        while (ckpt := latest_checkpoint(out)) is None or ckpt.steps < 1024:
            assert time.monotonic() < deadline, "no checkpoint within 120 s"
            assert proc.poll() is None, "training exited early"
            time.sleep(0.2)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    killed_at = latest_checkpoint(out).steps
    assert main(["--out", str(out), "--resume", "--total-steps", str(killed_at + 512)]) == 0
    assert _trained_steps(out) == killed_at + 512


def test_refuses_to_overwrite_or_resume_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*SHORT, "--out", str(out), "--resume"]) == 2
    assert "no checkpoint to resume from" in capsys.readouterr().err
    main([*SHORT, "--total-steps", "512", "--out", str(out)])
    assert main([*SHORT, "--total-steps", "512", "--out", str(out)]) == 2
    assert "holds a run already" in capsys.readouterr().err


def test_bad_values_and_files_are_named(tmp_path, capsys):
    assert main([*SHORT, "--gamma", "1.5", "--out", str(tmp_path / "a")]) == 2
    assert "ppo.gamma = 1.5" in capsys.readouterr().err
    assert main(["--env", "NoSuchEnv-v0", "--out", str(tmp_path / "b")]) == 2
    assert "NoSuchEnv-v0" in capsys.readouterr().err
    assert main(["--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "c")]) == 2
    assert "missing.toml: config file not found" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="must be a multiple of n_envs = 3"):
        TrainConfig(n_envs=3, vec_env="dummy")
    assert main([*SHORT, "--lr-schedule", "cosine", "--out", str(tmp_path / "d")]) == 2
    assert "ppo.lr_schedule = 'cosine'; choose one of ('constant', 'linear')" in (
        capsys.readouterr().err
    )


def test_linear_learning_rate_reaches_zero_at_total_steps(tmp_path):
    out = tmp_path / "run"
    args = ["--total-steps", "1024", "--lr-schedule", "linear", "--learning-rate", "3e-4"]
    assert main([*SHORT, *args, "--eval-every", "1024", "--out", str(out)]) == 0
    model = PPO.load(out / "model.zip", device="cpu")
    assert model.lr_schedule(1.0) == pytest.approx(3e-4)  # progress remaining 1: start
    assert model.lr_schedule(0.5) == pytest.approx(1.5e-4)
    # SB3 sets the rate when an update starts: the last one, at 1024 of 1024 samples.
    assert model.policy.optimizer.param_groups[0]["lr"] == 0.0


def test_config_file_with_unknown_key_is_rejected(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('env_id = "Pendulum-v1"\nn_envs = 1\n[ppo]\ngama = 0.9\n')
    with pytest.raises(ConfigError, match=r"run.toml: unknown key\(s\) \['ppo.gama'\]"):
        load_config_file(path)
    path.write_text('env_id = "Pendulum-v1"\nn_envs = 1\n[ppo]\ngamma = 0.9\n')
    assert load_config_file(path).ppo.gamma == 0.9


def test_init_from_loads_the_policy_weights_and_observation_statistics(tmp_path):
    config = TrainConfig(
        n_envs=2, vec_env="dummy", ppo=PpoConfig(samples_per_update=512, batch_size=128)
    )
    env = VecNormalize(make_training_env(config), norm_obs=True, norm_reward=False)
    try:
        model = new_model(config, env, tmp_path)
        start_from_policy(model, env, "walk", statistics_weight=512)
        shipped = PPO.load(resolve_policy("walk"), device="cpu").policy.state_dict()
        assert model.policy.state_dict().keys() == shipped.keys()
        for name, tensor in model.policy.state_dict().items():
            torch.testing.assert_close(tensor, shipped[name], rtol=0, atol=0)
        with (POLICY_DIR / "walk" / "vecnormalize.pkl").open("rb") as f:
            stats = pickle.load(f).obs_rms
        np.testing.assert_array_equal(env.obs_rms.mean, stats.mean)
        np.testing.assert_array_equal(env.obs_rms.var, stats.var)
        assert stats.count > 1e6 and env.obs_rms.count == 512  # re-estimated quickly
    finally:
        env.close()


def test_init_from_runs_and_names_what_does_not_fit(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--total-steps", "512", "--eval-every", "512", "--init-from", "walk"]
    assert main([*SHORT, *args, "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["init_from"] == "walk"
    assert _trained_steps(out) == 512  # the run's own count starts at 0
    assert main([*SHORT, "--init-from", "nosuch", "--out", str(tmp_path / "a")]) == 2
    assert "init_from: policy 'nosuch'" in capsys.readouterr().err
    wider = [*SHORT, "--hidden-units", "32", "--init-from", "walk", "--out", str(tmp_path / "b")]
    assert main(wider) == 2
    assert "its network does not fit" in capsys.readouterr().err


#: SHORT on the default vec env (BatchedSubprocVecEnv) with two workers.
BATCHED = [*SHORT[:5], "batched", *SHORT[6:], "--n-workers", "2"]


@pytest.mark.slow
def test_batched_training(tmp_path):
    assert SHORT[4:6] == ["--vec-env", "dummy"]
    out = tmp_path / "run"
    assert main([*BATCHED, "--total-steps", "512", "--eval-every", "512", "--out", str(out)]) == 0
    assert _trained_steps(out) == 512


def test_a_failed_start_leaves_no_worker_and_resume_refuses_init_from(tmp_path, capsys):
    assert main([*BATCHED, "--init-from", "nosuch", "--out", str(tmp_path / "a")]) == 2
    assert multiprocessing.active_children() == []  # the env's workers were closed
    out = tmp_path / "run"
    main([*SHORT, "--total-steps", "512", "--out", str(out)])
    assert main(["--out", str(out), "--resume", "--init-from", "walk"]) == 2
    assert "--init-from starts a new run" in capsys.readouterr().err


def test_a_checkpoint_loads_with_its_own_normaliser(tmp_path):
    out = tmp_path / "run"
    main([*SHORT, "--total-steps", "1024", "--checkpoint-every", "512", "--out", str(out)])
    first = out / "checkpoints" / "model_0000000512.zip"
    policy = Policy.load(first)
    assert policy._obs_scale is not None  # vecnormalize_0000000512.pkl, not none at all
    with (out / "checkpoints" / "vecnormalize_0000000512.pkl").open("rb") as f:
        np.testing.assert_array_equal(policy._obs_scale[0], pickle.load(f).obs_rms.mean)
    again = tmp_path / "again"
    assert (
        main([*SHORT, "--total-steps", "512", "--init-from", str(first), "--out", str(again)]) == 0
    )
