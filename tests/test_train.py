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

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from srb_env.task.observation import OBS_DIM, OBS_NAMES
from trainers.checkpoints import latest_checkpoint
from trainers.cli import train_main as main
from trainers.config import ConfigError, PpoConfig, TrainConfig, load_config_file
from trainers.envs import make_training_env
from trainers.policy import POLICY_DIR, Policy
from trainers.policy_file import read_policy_file
from trainers.run_lock import RunLockedError, run_lock
from trainers.train import inputs_to_reestimate, new_model, start_from_policy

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
    assert saved["env_id"] == ENV
    assert saved["ppo"]["samples_per_update"] == 512
    assert saved["ppo"]["gamma"] == 0.995  # the supplement's default
    assert (out / "vecnormalize.pkl").is_file()
    assert any((out / "tb").iterdir())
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
        "trainers.cli",
        "srb-train",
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


def _init_from_walk(tmp_path, env_kwargs):
    """Start a 2-env run from the shipped walk; returns (model state, statistics of the
    env after loading, re-estimated entries)."""
    config = TrainConfig(
        n_envs=2,
        vec_env="dummy",
        env_kwargs=env_kwargs,
        ppo=PpoConfig(samples_per_update=512, batch_size=128),
    )
    env = VecNormalize(make_training_env(config), norm_obs=True, norm_reward=False)
    try:
        model = new_model(config, env, tmp_path)
        wider = start_from_policy(model, env, "walk", calibration_steps=256)
        return model.policy.state_dict(), env.obs_rms, wider
    finally:
        env.close()


def test_init_from_loads_the_policy_weights_and_observation_statistics(tmp_path):
    state, rms, wider = _init_from_walk(tmp_path, {})
    shipped = read_policy_file(POLICY_DIR / "walk" / "policy.json")  # arrays, no pickle
    assert state.keys() == shipped.params.keys()
    for name, tensor in state.items():
        torch.testing.assert_close(tensor, torch.from_numpy(shipped.params[name]), rtol=0, atol=0)
    # Under the walk's own conditions every input keeps the walk's statistics, with their
    # own count: a few samples' worth would follow the new rollouts faster than PPO can.
    stats = shipped.normalizer
    assert wider == []
    np.testing.assert_array_equal(rms.mean, stats.mean)
    np.testing.assert_array_equal(rms.var, stats.training_var)  # not inf
    assert rms.count == stats.count > 1e6


def test_init_from_reestimates_the_inputs_the_new_conditions_vary_more_widely(tmp_path):
    commands = {"heading_commands": {"interval_s": 1.0, "max_turn_deg": 90.0}}
    _, rms, wider = _init_from_walk(tmp_path, commands)
    stats = read_policy_file(POLICY_DIR / "walk" / "policy.json").normalizer
    target = [OBS_NAMES.index("target_heading_cos"), OBS_NAMES.index("target_heading_sin")]
    assert set(target) <= set(wider)
    assert (rms.var[target] > 10 * stats.training_var[target]).all()
    kept = np.setdiff1d(np.arange(OBS_DIM), wider)
    np.testing.assert_array_equal(rms.mean[kept], stats.mean[kept])
    np.testing.assert_array_equal(rms.var[kept], stats.training_var[kept])


def test_inputs_to_reestimate_flags_a_wider_spread_or_a_shifted_mean():
    rng = np.random.default_rng(0)
    mean, var = np.zeros(5), np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    observations = np.column_stack(
        [
            rng.normal(0.0, 1.0, 4000),  # as in training
            rng.normal(0.0, 3.0, 4000),  # three times as wide
            rng.normal(3.0, 1.0, 4000),  # shifted by three standard deviations
            np.zeros(4000),  # never varied, and still constant
            rng.normal(0.0, 0.01, 4000),  # never varied, and now varied by 1 cm
        ]
    )
    flagged = inputs_to_reestimate(mean, var, observations)
    np.testing.assert_array_equal(flagged, [False, True, True, False, True])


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
    policy = Policy.load(first)  # reads policy_0000000512.json beside it
    assert policy.normalizer is not None  # vecnormalize_0000000512.pkl, not none at all
    with (out / "checkpoints" / "vecnormalize_0000000512.pkl").open("rb") as f:
        saved = pickle.load(f)  # noqa: S301  (the normaliser this test's own run wrote)
    np.testing.assert_array_equal(policy.normalizer.mean, saved.obs_rms.mean)
    again = tmp_path / "again"
    assert (
        main([*SHORT, "--total-steps", "512", "--init-from", str(first), "--out", str(again)]) == 0
    )


def test_a_run_writes_policy_files_whose_sb3_export_acts_the_same(tmp_path):
    """Every checkpoint and the end write a policy file; a checkpoint evaluates on its
    run's env (here with the body anchor); the final SB3 files give Policy's actions."""
    out = tmp_path / "run"
    body = ["--env-kwargs", '{"reference_anchor": "body"}', "--checkpoint-every", "512"]
    body += ["--eval-every", "512"]
    assert main([*SHORT, *body, "--total-steps", "1024", "--out", str(out)]) == 0
    trained_on = (ENV, {"reference_anchor": "body"})
    assert Policy.load(out).trained_on == trained_on
    checkpoint = out / "checkpoints" / "model_0000000512.zip"
    assert Policy.load(checkpoint).trained_on == trained_on  # policy_0000000512.json
    for name in ("policy_0000000512.json", "policy_0000000512.npz"):
        (out / "checkpoints" / name).unlink()
    assert Policy.load(checkpoint, trust_pickle=True).trained_on == trained_on  # config.json
    policy = Policy.load(out)
    env = gym.make(ENV, terrain={"kind": "heightfield", "amplitude_m": 0.2})
    venv = DummyVecEnv([lambda: gym.make(ENV)])
    normalizer = VecNormalize.load(str(out / "vecnormalize.pkl"), venv)
    normalizer.training = False
    model = PPO.load(out / "model.zip", device="cpu")
    obs, _ = env.reset(seed=0)
    for _ in range(100):
        expected, _ = model.predict(normalizer.normalize_obs(obs), deterministic=True)
        action = policy(obs, 10)
        np.testing.assert_allclose(action, expected, atol=1e-5)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    rows = list(csv.DictReader((out / "eval.csv").open()))
    assert all(int(r["qp_fallbacks"]) >= 0 and int(r["train_qp_fallbacks"]) >= 0 for r in rows)


def test_a_second_run_on_a_locked_directory_is_refused_naming_the_first(tmp_path, capsys):
    out = tmp_path / "run"
    with run_lock(out):
        assert main([*SHORT, "--total-steps", "512", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"another srb-train is working on it (pid {os.getpid()}" in err
    assert not (out / "config.json").exists()
    # kill -9 of the holder releases the lock: it is never stale.
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLD_LOCK, str(out)], stdout=subprocess.PIPE, text=True
    )
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(RunLockedError, match=f"pid {holder.pid}"), run_lock(out):
        pass
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait()
    with run_lock(out):
        pass


HOLD_LOCK = """
import sys, time
from pathlib import Path
from trainers.run_lock import run_lock
with run_lock(Path(sys.argv[1])):
    print("locked", flush=True)
    time.sleep(600)
"""


@pytest.mark.slow
def test_two_runs_started_on_one_directory_leave_one_run(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "trainers.cli", "srb-train", *SHORT, "--total-steps", "1e6"]
    first = subprocess.Popen([*cmd, "--out", str(out)], stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not (out / "config.json").is_file():
            assert time.monotonic() < deadline
            assert first.poll() is None
            time.sleep(0.2)
        second = subprocess.run(
            [*cmd, "--out", str(out), "--seed", "1"], capture_output=True, text=True
        )
    finally:
        os.kill(first.pid, signal.SIGKILL)
        first.wait()
    assert second.returncode == 2
    assert f"pid {first.pid}" in second.stderr
    assert json.loads((out / "config.json").read_text())["seed"] == 0  # the first run's


def test_resume_cleans_temp_files_and_writes_the_resumed_evaluation(tmp_path, capsys):
    """A run killed while evaluating at its newest checkpoint (the row is missing, the
    file's last row truncated) resumes with that row written; the temp files a kill -9
    leaves are removed."""
    out = tmp_path / "run"
    args = ["--checkpoint-every", "512", "--eval-every", "512"]
    assert main([*SHORT, *args, "--total-steps", "1024", "--out", str(out)]) == 0
    path = out / "eval.csv"
    lines = path.read_text().splitlines()
    assert [line.split(",")[0] for line in lines[1:]] == ["512", "1024"]
    path.write_text("\n".join([*lines[:2], lines[2][:9]]) + "\n")  # row 1024 cut short
    left = [out / ".eval.partial-k1ll3d9x.csv", out / "checkpoints" / ".model.partial-ab.zip"]
    for stale in left:
        stale.write_bytes(b"partial")
    assert main(["--out", str(out), "--resume", "--total-steps", "1536"]) == 0
    err = capsys.readouterr().err
    assert "eval.csv: line 3 is incomplete" in err
    assert "removed" in err
    assert not any(p.exists() for p in left)
    rows = list(csv.DictReader(path.open()))
    assert [int(r["samples"]) for r in rows] == [512, 1024, 1536]


def test_a_corrupt_newest_checkpoint_falls_back_to_the_one_before(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--checkpoint-every", "512", "--eval-every", "4096"]
    assert main([*SHORT, *args, "--total-steps", "1024", "--out", str(out)]) == 0
    newest = out / "checkpoints" / "model_0000001024.zip"
    newest.write_bytes(newest.read_bytes()[:1000])  # truncated
    assert main(["--out", str(out), "--resume", "--total-steps", "1536"]) == 0
    assert "model_0000001024.zip cannot be loaded" in capsys.readouterr().err
    assert newest.with_name("model_0000001024.zip.corrupt").is_file()
    assert _trained_steps(out) == 1536


def test_bad_keywords_types_and_outputs_are_clear_errors_before_the_work(tmp_path, capsys):
    assert main([*SHORT, "--env-kwargs", '{"nosuch": 1}', "--out", str(tmp_path / "a")]) == 2
    assert "unexpected keyword argument 'nosuch'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*SHORT, "--env-kwargs", "[1]", "--out", str(tmp_path / "a")])
    assert "expected a JSON object" in capsys.readouterr().err
    config = tmp_path / "c.toml"
    config.write_text('normalize_obs = "no"\n')
    assert main(["--config", str(config), "--out", str(tmp_path / "b")]) == 2
    assert "normalize_obs = 'no' must be true or false" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"ppo\.n_epochs = 2\.5 must be an integer"):
        TrainConfig(ppo=PpoConfig(n_epochs=2.5))
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main([*SHORT, "--out", str(blocker / "run")]) == 2
    assert f"--out {blocker / 'run'}: cannot write there" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_refused_up_front(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    assert main([*SHORT, "--out", str(folder / "run")]) == 2
    assert "cannot write there" in capsys.readouterr().err


def test_out_named_like_a_clip_trains_on_the_built_in_clip(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*SHORT, "--total-steps", "512", "--eval-every", "512", "--out", "walk"]) == 0
    assert Policy.load("./walk").trained_on == (ENV, {})


def test_training_counts_qp_fallbacks_in_eval_csv(tmp_path):
    import dataclasses

    from srb_env.sim.contact_qp import ContactQp
    from trainers.callbacks import PeriodicEvaluation

    config = TrainConfig(
        n_envs=2, vec_env="dummy", ppo=PpoConfig(samples_per_update=512, batch_size=128)
    )
    env = VecNormalize(make_training_env(config), norm_obs=True, norm_reward=False)
    for monitored in env.venv.envs:  # one ADMM iteration per solve: fallbacks
        sim = monitored.unwrapped.simulation
        capped = dataclasses.replace(sim.srb.qp.settings, max_iter=1, check_termination=1)
        sim.srb.qp = ContactQp(sim.body_params, capped)
    try:
        model = new_model(config, env, tmp_path)
        evaluation = PeriodicEvaluation(tmp_path, ENV, {}, 512, 1, 0.5)
        model.learn(512, callback=evaluation)
    finally:
        env.close()
    (row,) = csv.DictReader((tmp_path / "eval.csv").open())
    assert 0 < int(row["train_qp_fallbacks"]) <= 512
    assert int(row["train_qp_fallbacks"]) == evaluation.train_qp_fallbacks
    assert int(row["qp_fallbacks"]) >= 0  # the evaluation's own env is not capped
