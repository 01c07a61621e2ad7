"""``LeanPPO``: SB3's PPO with less overhead per sample, the same algorithm and settings.

* The collection runs under ``torch.inference_mode`` (SB3: ``no_grad``; no tensor of it
  reaches the update), with the policy's forward pass written out
  (:func:`closed_form_forward`), and ``learn`` without ``torch.distributions``'
  argument checks (:func:`unchecked_distributions`): the same numbers, bit for bit.
* The update (``train``) is SB3's ``PPO.train`` (the same minibatch order from numpy's
  global generator, loss, gradient clip, Adam and logged statistics) with the gradients
  in closed form (:mod:`trainers.ppo_update`), the rollout made tensors once, the
  gradient clip and Adam on flat buffers (``FlatAdam``, on the torch optimiser's own
  state), the rollout shuffled once per epoch and the statistics read once per update.
  The result equals SB3's to float32 rounding (a test compares one update).

Its files are SB3's: ``PPO.load`` reads them, ``LeanPPO.load`` reads SB3's.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import explained_variance

from trainers.ppo_update import (
    STAT_NAMES,
    ActorCriticGradients,
    FlatAdam,
    LossWeights,
    Minibatch,
    actor_critic,
    sample_actions,
)


@contextlib.contextmanager
def unchecked_distributions() -> Iterator[None]:
    """``torch.distributions``' argument checks off (restored after): they only test the
    Gaussian's parameters and the samples scored, computing nothing that is used. NaNs
    are still refused with their names: by the env, as actions (``SRBTrackEnv.step``)."""
    Distribution = torch.distributions.Distribution
    checked = Distribution._validate_args
    Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        Distribution.set_default_validate_args(checked)


@contextlib.contextmanager
def closed_form_forward(policy: ActorCriticPolicy) -> Iterator[None]:
    """``policy``'s forward pass (what the collection calls) as :func:`sample_actions`
    on its own tensors while the context lasts: SB3's numbers without its module and
    distribution objects."""
    actor, critic = actor_critic(policy)
    policy.forward = functools.partial(sample_actions, actor, critic, policy.log_std)
    try:
        yield
    finally:
        del policy.forward


class LeanPPO(PPO):
    """SB3's PPO with the collection and update of the module docstring.

    Needs SB3's Gaussian ``MlpPolicy`` with tanh layers, no value clipping and no KL
    early stop (srb-train's settings); anything else is refused when it trains."""

    def collect_rollouts(self, *args, **kwargs) -> bool:
        with torch.inference_mode(), closed_form_forward(self.policy):
            return super().collect_rollouts(*args, **kwargs)

    def learn(self, *args, **kwargs) -> LeanPPO:
        with unchecked_distributions():
            return super().learn(*args, **kwargs)

    def train(self) -> None:
        """One update: ``n_epochs`` passes over the rollout in minibatches of
        ``batch_size`` (SB3's ``PPO.train``, closed-form gradients)."""
        if self.clip_range_vf is not None or self.target_kl is not None:
            raise ValueError("LeanPPO trains without clip_range_vf and target_kl")
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        weights = LossWeights(
            self.clip_range(self._current_progress_remaining), self.ent_coef, self.vf_coef
        )
        gradients = ActorCriticGradients(self.policy)
        adam = FlatAdam(self.policy.optimizer, gradients.parameters)
        rollout = Minibatch.of_rollout(self.rollout_buffer)
        stat_sums = torch.zeros(len(STAT_NAMES))
        for _ in range(self.n_epochs):
            epoch_kl = torch.zeros(())
            # numpy's global generator, as SB3's RolloutBuffer.get: the same order.
            order = np.random.permutation(len(rollout))  # noqa: NPY002
            shuffled = rollout.take(order)
            for start in range(0, len(rollout), self.batch_size):
                stats = gradients.compute(shuffled.rows(start, start + self.batch_size), weights)
                stat_sums += stats[:-1]  # the last entry is the loss
                epoch_kl += stats[STAT_NAMES.index("approx_kl")]
                adam.clip_grad_norm(self.max_grad_norm)
                adam.step()
            self._n_updates += 1
        adam.store()
        self._record(stat_sums, epoch_kl, stats[-1], weights.clip_range, len(rollout))

    def _record(
        self,
        stat_sums: torch.Tensor,
        last_epoch_kl: torch.Tensor,
        last_loss: torch.Tensor,
        clip_range: float,
        samples: int,
    ) -> None:
        """SB3's ``train/`` log entries: the statistics' means over the update's minibatches
        (the KL's over the last epoch, as SB3 logs it), the last minibatch's loss."""
        per_epoch = -(-samples // self.batch_size)
        means = (stat_sums / (per_epoch * self.n_epochs)).tolist()
        logged = dict(zip(STAT_NAMES, means, strict=True))
        logged["approx_kl"] = last_epoch_kl.item() / per_epoch  # SB3 logs the last epoch's
        for name, value in logged.items():
            self.logger.record(f"train/{name}", value)
        self.logger.record("train/loss", last_loss.item())
        buffer = self.rollout_buffer
        self.logger.record(
            "train/explained_variance",
            explained_variance(buffer.values.flatten(), buffer.returns.flatten()),
        )
        self.logger.record("train/std", torch.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip_range)
