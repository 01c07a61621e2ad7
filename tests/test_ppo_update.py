"""srb-train's PPO update (``trainers.ppo_update``, ``trainers.lean_ppo``) against SB3's:
closed-form gradients against autograd's, one whole update against ``PPO.train``, the
collection bit for bit, and refusals of what the closed form does not cover."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from trainers.callbacks import PeriodicEvaluation
from trainers.config import PpoConfig, TrainConfig
from trainers.envs import make_training_env
from trainers.lean_ppo import LeanPPO, unchecked_distributions
from trainers.ppo_update import (
    STAT_NAMES,
    ActorCriticGradients,
    FlatAdam,
    LossWeights,
    Minibatch,
    Mlp,
)
from trainers.train import new_model

ENV = "SRBTrack-Walk-v0"
CONFIG = TrainConfig(
    n_envs=2, vec_env="dummy", ppo=PpoConfig(samples_per_update=512, batch_size=128)
)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A LeanPPO model after one update of the walk, with its last rollout."""
    env = VecNormalize(make_training_env(CONFIG), norm_obs=True, norm_reward=False)
    try:
        model = new_model(CONFIG, env, tmp_path_factory.mktemp("run"))
        model.learn(512)
    finally:
        env.close()
    return model


def _sb3_loss(policy, batch, weights: LossWeights) -> torch.Tensor:
    """SB3's ``PPO.train`` loss on ``batch`` (its lines, for autograd)."""
    values, log_prob, entropy = policy.evaluate_actions(batch.observations, batch.actions)
    advantages = batch.advantages
    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    ratio = torch.exp(log_prob - batch.old_log_prob)
    eps = weights.clip_range
    policy_loss = -torch.min(advantages * ratio, advantages * ratio.clamp(1 - eps, 1 + eps)).mean()
    value_loss = torch.nn.functional.mse_loss(batch.returns, values.flatten())
    return policy_loss + weights.ent_coef * -entropy.mean() + weights.vf_coef * value_loss


def test_closed_form_gradients_equal_autograds_with_the_clip_engaged(trained):
    policy = trained.policy
    rollout = Minibatch.of_rollout(trained.rollout_buffer)
    batch = rollout.take(np.arange(0, 512, 2))
    # Old log-probabilities spread so that ratios fall on both sides of the clip range.
    rng = np.random.default_rng(0)
    shift = torch.from_numpy(rng.uniform(-0.6, 0.6, len(batch.returns)).astype(np.float32))
    batch = dataclasses.replace(batch, old_log_prob=batch.old_log_prob + shift)
    weights = LossWeights(0.2, ent_coef=0.01, vf_coef=0.5)
    gradients = ActorCriticGradients(policy)
    FlatAdam(policy.optimizer, gradients.parameters)  # allocates the gradients
    stats = gradients.compute(batch, weights)
    closed_form = [p.grad.clone() for p in gradients.parameters]
    assert 0.2 < float(stats[STAT_NAMES.index("clip_fraction")]) < 0.9

    for p in gradients.parameters:
        p.grad = None
    with unchecked_distributions():
        loss = _sb3_loss(policy, batch, weights)
    loss.backward()
    assert float(stats[-1]) == pytest.approx(float(loss.detach()), rel=1e-5)
    for p, mine in zip(gradients.parameters, closed_form, strict=True):
        scale = float(p.grad.abs().max())
        assert scale > 0
        np.testing.assert_allclose(mine, p.grad, rtol=0, atol=1e-5 * scale)


def test_one_update_equals_sb3s_update(trained):
    """The same rollout, weights, Adam state and minibatch order: LeanPPO's update and
    SB3's ``PPO.train`` (autograd) end within float32 rounding of each other."""
    policy = trained.policy
    weights0 = copy.deepcopy(policy.state_dict())
    adam0 = copy.deepcopy(policy.optimizer.state_dict())
    ends, logs, adams = {}, {}, {}
    for cls in (PPO, LeanPPO):
        policy.load_state_dict(weights0)
        policy.optimizer.load_state_dict(copy.deepcopy(adam0))  # Adam steps its state in place
        trained.__class__ = cls
        np.random.seed(3)  # noqa: NPY002  (SB3 draws its minibatches from it)
        with unchecked_distributions():
            trained.train()
        ends[cls] = copy.deepcopy(policy.state_dict())
        adams[cls] = copy.deepcopy(policy.optimizer.state_dict()["state"])
        logs[cls] = dict(trained.logger.name_to_value)
    trained.__class__ = LeanPPO
    for key, start in weights0.items():
        change = float((ends[PPO][key] - start).abs().max())
        assert change > 0, key
        difference = float((ends[PPO][key] - ends[LeanPPO][key]).abs().max())
        assert difference <= 1e-3 * change, key
    for index, state in adams[PPO].items():  # Adam's state is written back to torch's
        lean = adams[LeanPPO][index]
        assert (
            float(lean["step"]) == float(state["step"]) == float(adam0["state"][index]["step"]) + 40
        )
        for moment in ("exp_avg", "exp_avg_sq"):
            scale = float(state[moment].abs().max())
            np.testing.assert_allclose(lean[moment], state[moment], rtol=0, atol=1e-3 * scale)
    for name in (*STAT_NAMES, "loss", "std", "explained_variance"):
        assert logs[LeanPPO][f"train/{name}"] == pytest.approx(
            logs[PPO][f"train/{name}"], rel=1e-3, abs=1e-6
        ), name


def test_the_collection_is_sb3s_bit_for_bit(tmp_path):
    """LeanPPO's collection (inference mode, no distribution checks) and SB3's from the
    same seed, with a periodic evaluation inside: the same rollout and normaliser; the
    checks are back on after."""
    rollouts = {}
    for cls in (PPO, LeanPPO):
        env = VecNormalize(make_training_env(CONFIG), norm_obs=True, norm_reward=False)
        run_dir = tmp_path / cls.__name__
        run_dir.mkdir()
        try:
            model = new_model(CONFIG, env, run_dir)
            model.__class__ = cls
            evaluation = PeriodicEvaluation(run_dir, ENV, {}, 256, 1, 0.2)
            model.learn(512, callback=evaluation)
            rollout = Minibatch.of_rollout(model.rollout_buffer)
            rollouts[cls] = (rollout, env.obs_rms.mean.copy())
        finally:
            env.close()
    (sb3, sb3_mean), (lean, lean_mean) = rollouts.values()
    for name in ("observations", "actions", "old_log_prob", "advantages", "returns"):
        assert torch.equal(getattr(sb3, name), getattr(lean, name)), name
    np.testing.assert_array_equal(sb3_mean, lean_mean)
    assert torch.distributions.Distribution._validate_args


def test_what_the_closed_form_does_not_cover_is_refused(trained):
    with pytest.raises(ValueError, match="alternating Linear and Tanh"):
        Mlp.of(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.ReLU()), torch.nn.Linear(4, 1))
    trained.clip_range_vf = lambda _: 0.2
    try:
        with pytest.raises(ValueError, match="clip_range_vf"):
            trained.train()
    finally:
        trained.clip_range_vf = None
