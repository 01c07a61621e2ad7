"""``srb-train --backend rllib``: a short run on a local Ray (loopback) with 2 env runners,
its policy file read by srb-eval, the export acting as RLlib's own module, resume."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from trainers.cli import eval_main
from trainers.cli import train_main as main
from trainers.config import ConfigError, TrainConfig
from trainers.envs import make_env
from trainers.policy import Policy
from trainers.policy_file import read_policy_file

pytest.importorskip("ray.rllib", reason="the ray extra: pip install 'srb-track[ray]'")

from ray.rllib.connectors.env_to_module import MeanStdFilter
from ray.rllib.core.rl_module import RLModule
from ray.rllib.utils.filter import MeanStdFilter as RllibMeanStdFilter
from ray.rllib.utils.filter import RunningStat

from trainers.rllib_backend import (
    MODULE_ID,
    algorithm_config,
    latest_checkpoint,
)

ENV = "SRBTrack-Walk-v0"
SHORT = ["--backend", "rllib", "--env-runners", "2", "--n-envs", "2", "--env", ENV]
SHORT += ["--samples-per-update", "512", "--batch-size", "128", "--n-epochs", "2"]
SHORT += ["--eval-episodes", "2", "--eval-episode-s", "1"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """One short RLlib run, 2 updates of 512 samples, shared by the tests here."""
    out = tmp_path_factory.mktemp("rllib") / "run"
    args = ["--total-steps", "1024", "--checkpoint-every", "512", "--eval-every", "512"]
    assert main([*SHORT, *args, "--out", str(out)]) == 0
    return out


def test_a_short_run_writes_checkpoints_evaluations_and_a_policy_file(run_dir):
    contents = read_policy_file(run_dir / "policy.json")
    assert contents.samples == 1024
    assert contents.env_id == ENV
    assert contents.policy_hidden == contents.value_hidden == (64, 64)
    assert contents.normalizer is not None
    assert contents.normalizer.count >= 1024
    assert latest_checkpoint(run_dir)[0] == 1024
    assert (run_dir / "checkpoints" / "policy_0000000512.json").is_file()
    rows = list(csv.DictReader((run_dir / "eval.csv").open()))
    assert [int(r["samples"]) for r in rows] == [512, 1024]
    assert all(0 <= float(r["survival"]) <= 1 for r in rows)
    assert json.loads((run_dir / "config.json").read_text())["backend"] == "rllib"


def test_srb_eval_reads_the_run(run_dir, tmp_path, capsys):
    out = tmp_path / "eval"
    args = [str(run_dir), "--episodes", "1", "--episode-s", "0.5", "--out", str(out)]
    assert eval_main(args) == 0
    assert (out / "episodes.csv").is_file()
    assert ENV in capsys.readouterr().out


def _rllib_actions(checkpoint, observation_space, observations: np.ndarray) -> np.ndarray:
    """RLlib's own deterministic actions: its MeanStdFilter state and its module from the
    run's Ray checkpoint, its action distribution's deterministic sample, clipped to the
    action space as the env runners' clip_actions does."""
    module = RLModule.from_checkpoint(
        checkpoint / "learner_group" / "learner" / "rl_module" / MODULE_ID
    )
    connector = MeanStdFilter()
    connector.input_observation_space = observation_space
    connector.restore_from_path(
        checkpoint / "env_runner" / "env_to_module_connector" / "MeanStdFilter"
    )
    (agent,) = connector.get_state().values()
    rllib_filter = RllibMeanStdFilter(tuple(agent["shape"]), clip=agent["clip_by_value"])
    rllib_filter.running_stats = RunningStat.from_state(agent["running_stats"][0])
    normalised = np.stack([rllib_filter(o, update=False) for o in observations])
    with torch.no_grad():
        out = module.forward_inference({"obs": torch.from_numpy(normalised)})
    dist = module.get_inference_action_dist_cls().from_logits(out["action_dist_inputs"])
    actions = dist.to_deterministic().sample().numpy()
    space = module.action_space
    return np.clip(actions, space.low, space.high)


def test_the_exported_policy_acts_as_rllib_does(run_dir):
    env = make_env(ENV, {})
    obs, _ = env.reset(seed=3)
    observations, rng = [], np.random.default_rng(0)
    for _ in range(60):
        observations.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample() * 0.2)
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(1000)))
    env.close()
    observations = np.asarray(observations, dtype=np.float32)
    policy = Policy.load(run_dir / "policy.json")
    ours = np.stack([policy(o, env.action_space.shape[0]) for o in observations])
    theirs = _rllib_actions(latest_checkpoint(run_dir)[1], env.observation_space, observations)
    np.testing.assert_allclose(ours, theirs, atol=1e-5)


@pytest.mark.slow  # a second Ray start; the short run above stays in the default suite
def test_resume_continues_from_the_ray_checkpoint(run_dir):
    assert main(["--out", str(run_dir), "--resume", "--total-steps", "1536"]) == 0
    assert read_policy_file(run_dir / "policy.json").samples == 1536
    rows = list(csv.DictReader((run_dir / "eval.csv").open()))
    assert [int(r["samples"]) for r in rows] == [512, 1024, 1536]


def test_settings_reach_rllib_and_bad_ones_are_named():
    config = TrainConfig(backend="rllib", env_runners=4, n_envs=8)
    ppo_config = algorithm_config(config)
    assert ppo_config.num_env_runners == 4
    assert ppo_config.num_envs_per_env_runner == 2
    assert ppo_config.gamma == 0.995
    assert ppo_config.lambda_ == 0.95
    assert ppo_config.train_batch_size_per_learner == 16384
    assert ppo_config.minibatch_size == 256
    assert ppo_config.num_epochs == 10
    model = ppo_config.model_config
    assert model["fcnet_hiddens"] == [64, 64]
    assert model["fcnet_activation"] == "tanh"
    assert model["free_log_std"]
    assert not model["vf_share_layers"]
    with pytest.raises(ConfigError, match="env_runners = 3"):
        TrainConfig(backend="rllib", env_runners=3)
    with pytest.raises(ConfigError, match="init_from"):
        TrainConfig(backend="rllib", init_from="walk")
