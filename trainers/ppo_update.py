"""PPO's update in closed form: SB3's clipped-surrogate loss and its gradients written out
for srb-train's actor-critic, without autograd.

The policy is SB3's ``ActorCriticPolicy`` as ``trainers.train.new_model`` builds it:
separate tanh MLPs for the Gaussian's mean and for the value (``mlp_extractor``'s
``policy_net`` / ``value_net`` plus the linear ``action_net`` / ``value_net`` heads) and a
state-independent log standard deviation. For a minibatch of B samples (observations x,
actions a, old log-probabilities, advantages A, returns R) the loss is SB3's
``PPO.train``'s::

    A_n  = (A - mean A) / (std A + 1e-8)                  (unbiased std)
    r    = exp(log pi(a|x) - log pi_old)
    L_pg = -mean(min(A_n r, A_n clip(r, 1 - eps, 1 + eps)))
    L_v  = mean((R - V(x))^2)
    L_H  = -mean(H),  H = sum_j (1/2 + log(2 pi)/2 + log sigma_j)
    L    = L_pg + c_H L_H + c_v L_v

with log pi(a|x) = sum_j [-(a_j - mu_j)^2 / (2 sigma_j^2) - log sigma_j - log(2 pi)/2].
Its gradient with respect to log pi is ``-A_n r / B`` where the unclipped term is the
minimum or r lies inside the clip range, else 0; with respect to mu ``(a - mu) /
sigma^2`` times that, to log sigma ``((a - mu)^2 / sigma^2 - 1)`` times that summed over
the batch, minus c_H; to V ``-2 c_v (R - V) / B``; the MLPs back-propagate these through
their tanh layers (d tanh = 1 - tanh^2). The forward pass uses the same ``addmm`` as
``torch.nn.Linear``; the gradients agree with autograd's to float32 rounding (a test).

Why: autograd's graph, SB3's per-minibatch sampling, Adam's per-tensor loop and the
gradient clip's parameter walk cost about three times the arithmetic on these small
networks (docs/benchmarks.md, "PPO's own overhead").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.policies import ActorCriticPolicy

#: log(2 pi) / 2, the Gaussian's normalising constant per action dimension.
HALF_LOG_TWO_PI = 0.5 * math.log(2.0 * math.pi)
#: SB3's guard in the advantage normalisation.
ADVANTAGE_STD_EPS = 1e-8


@dataclass(frozen=True)
class Mlp:
    """A tanh MLP's parameters, input to output: ``weights[k]`` (out, in) and
    ``biases[k]`` (out,), tanh after every layer but the last (views of the policy's
    own tensors, so the optimiser's updates show here)."""

    weights: tuple[torch.Tensor, ...]
    biases: tuple[torch.Tensor, ...]

    @classmethod
    def of(cls, hidden: torch.nn.Sequential, head: torch.nn.Linear) -> Mlp:
        """The MLP of SB3's ``hidden`` (Linear, Tanh, ...) followed by the linear ``head``;
        other layer kinds are refused."""
        linears = [m for m in hidden if isinstance(m, torch.nn.Linear)] + [head]
        others = [m for m in hidden if not isinstance(m, torch.nn.Linear | torch.nn.Tanh)]
        if others or len(hidden) != 2 * (len(linears) - 1):
            raise ValueError(f"expected alternating Linear and Tanh layers, got {hidden}")
        return cls(tuple(m.weight for m in linears), tuple(m.bias for m in linears))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Every layer's output for the (B, in) input ``x``: ``[x, h_1, ..., h_n, out]``."""
        outputs = [x]
        last = len(self.weights) - 1
        for k, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            linear = torch.addmm(bias, outputs[-1], weight.t())
            outputs.append(linear if k == last else torch.tanh(linear))
        return outputs

    def backward(
        self,
        outputs: list[torch.Tensor],
        d_out: torch.Tensor,
        grad_weights: tuple[torch.Tensor, ...],
        grad_biases: tuple[torch.Tensor, ...],
    ) -> None:
        """Write the gradients of a loss with respect to the weights and biases into
        ``grad_weights`` / ``grad_biases`` (their shapes), given ``outputs`` of
        :meth:`forward` and the loss's gradient ``d_out`` (B, out) at the output."""
        d = d_out
        for k in range(len(self.weights) - 1, -1, -1):
            torch.mm(d.t(), outputs[k], out=grad_weights[k])
            torch.sum(d, dim=0, out=grad_biases[k])
            if k:
                d = torch.mm(d, self.weights[k]).mul_(1.0 - outputs[k].square())


@dataclass(frozen=True)
class Minibatch:
    """Samples of the rollout, float32 tensors: observations (B, obs), actions (B, act),
    old log-probabilities, advantages and returns (B,)."""

    observations: torch.Tensor
    actions: torch.Tensor
    old_log_prob: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor

    @classmethod
    def of_rollout(cls, buffer: RolloutBuffer) -> Minibatch:
        """The whole rollout buffer, made tensors once per update in SB3's sample order
        (env-major, ``RolloutBuffer.swap_and_flatten``)."""

        def flat(array: np.ndarray) -> torch.Tensor:
            if not buffer.generator_ready:  # SB3's get() flattens its arrays in place
                array = buffer.swap_and_flatten(array)
            return torch.from_numpy(np.ascontiguousarray(array, np.float32)).reshape(len(array), -1)

        return cls(
            flat(buffer.observations),
            flat(buffer.actions),
            flat(buffer.log_probs)[:, 0],
            flat(buffer.advantages)[:, 0],
            flat(buffer.returns)[:, 0],
        )

    def __len__(self) -> int:
        return len(self.returns)

    def take(self, indices: np.ndarray) -> Minibatch:
        """The samples at ``indices`` (int64 array), copied in that order."""
        rows = torch.from_numpy(indices)
        return Minibatch(*(getattr(self, f.name)[rows] for f in fields(self)))

    def rows(self, start: int, stop: int) -> Minibatch:
        """Samples ``start`` to ``stop`` (views)."""
        return Minibatch(*(getattr(self, f.name)[start:stop] for f in fields(self)))


def actor_critic(policy: ActorCriticPolicy) -> tuple[Mlp, Mlp]:
    """(actor, critic): the MLPs of SB3's policy for the Gaussian's mean and the value."""
    extractor = policy.mlp_extractor
    return Mlp.of(extractor.policy_net, policy.action_net), Mlp.of(
        extractor.value_net, policy.value_net
    )


def sample_actions(
    actor: Mlp, critic: Mlp, log_std: torch.Tensor, obs: torch.Tensor, deterministic: bool = False
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """SB3's ``ActorCriticPolicy.forward`` for the Gaussian MLP policy, op for op (the
    same numbers and draws from torch's generator, bit for bit, a test): (B, act)
    actions, (B, 1) values and (B,) log-probabilities for (B, obs) observations."""
    obs = obs.float()
    mean = actor.forward(obs)[-1]
    values = critic.forward(obs)[-1]
    std = torch.ones_like(mean) * log_std.exp()
    actions = mean if deterministic else mean + torch.empty_like(mean).normal_() * std
    log_prob = -((actions - mean) ** 2) / (2 * std**2) - std.log() - HALF_LOG_TWO_PI
    return actions, values, log_prob.sum(dim=1)


@dataclass(frozen=True)
class LossWeights:
    """The PPO loss's settings: clip range eps, entropy weight c_H, value weight c_v."""

    clip_range: float
    ent_coef: float
    vf_coef: float


#: What :meth:`ActorCriticGradients.compute` returns, in order (SB3's logged names).
STAT_NAMES = ("policy_gradient_loss", "value_loss", "entropy_loss", "clip_fraction", "approx_kl")


class ActorCriticGradients:
    """The loss's gradients for one SB3 actor-critic, written into its parameters'
    ``.grad`` tensors (:class:`FlatAdam` allocates them)."""

    def __init__(self, policy: ActorCriticPolicy):
        self.actor, self.critic = actor_critic(policy)
        self.log_std = policy.log_std
        self.parameters = [p for p in policy.parameters() if p.requires_grad]
        listed = {id(p) for p in (*self.actor.weights, *self.actor.biases, self.log_std)}
        listed |= {id(p) for p in (*self.critic.weights, *self.critic.biases)}
        if {id(p) for p in self.parameters} != listed:
            raise ValueError("the policy has parameters outside its actor, critic and log std")

    def compute(self, batch: Minibatch, weights: LossWeights) -> torch.Tensor:
        """Gradients of the PPO loss on ``batch`` into the parameters' ``.grad``; returns
        (6,): the five :data:`STAT_NAMES` and the total loss L."""
        with torch.no_grad():
            return self._compute(batch, weights)

    def _compute(self, batch: Minibatch, weights: LossWeights) -> torch.Tensor:
        n = len(batch)
        actor_outputs = self.actor.forward(batch.observations)
        critic_outputs = self.critic.forward(batch.observations)
        values = critic_outputs[-1][:, 0]
        inv_var = torch.exp(-2.0 * self.log_std)
        error = batch.actions - actor_outputs[-1]
        log_prob = (
            error.square().mul(-0.5 * inv_var).sum(dim=1)
            - self.log_std.sum()
            - HALF_LOG_TWO_PI * len(self.log_std)
        )
        advantages = batch.advantages
        if n > 1:  # SB3: a single sample is not normalised
            advantages = (advantages - advantages.mean()) / (advantages.std() + ADVANTAGE_STD_EPS)
        log_ratio = log_prob - batch.old_log_prob
        ratio = torch.exp(log_ratio)
        eps = weights.clip_range
        unclipped = advantages * ratio
        clipped = advantages * torch.clamp(ratio, 1.0 - eps, 1.0 + eps)
        policy_loss = -torch.minimum(unclipped, clipped).mean()
        value_loss = (batch.returns - values).square().mean()
        entropy_loss = -(0.5 + HALF_LOG_TWO_PI + self.log_std).sum()
        loss = policy_loss + weights.ent_coef * entropy_loss + weights.vf_coef * value_loss

        # d L / d log pi: through the surrogate's minimum (the clamp passes no gradient
        # outside [1 - eps, 1 + eps]).
        inside = (ratio >= 1.0 - eps) & (ratio <= 1.0 + eps)
        d_log_prob = torch.where((unclipped <= clipped) | inside, unclipped, 0.0).mul_(-1.0 / n)
        d_mean = error.mul(inv_var).mul_(d_log_prob[:, None])
        self.actor.backward(
            actor_outputs, d_mean, self._grads(self.actor.weights), self._grads(self.actor.biases)
        )
        d_log_std = (error.square().mul(inv_var) - 1.0).mul_(d_log_prob[:, None]).sum(dim=0)
        self.log_std.grad.copy_(d_log_std - weights.ent_coef)
        d_values = (values - batch.returns).mul_(2.0 * weights.vf_coef / n)
        self.critic.backward(
            critic_outputs,
            d_values[:, None],
            self._grads(self.critic.weights),
            self._grads(self.critic.biases),
        )
        clip_fraction = ((ratio - 1.0).abs() > eps).float().mean()
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        return torch.stack((policy_loss, value_loss, entropy_loss, clip_fraction, approx_kl, loss))

    @staticmethod
    def _grads(params: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, ...]:
        return tuple(p.grad for p in params)


class FlatAdam:
    """Adam and the gradient-norm clip over all of a model's parameters at once.

    The parameters, their gradients and Adam's two moments are views of four flat
    buffers, so that a step is a few vector operations whatever the number of tensors
    (``torch.optim.Adam`` loops over them in Python). The update rule is
    ``torch.optim.Adam``'s without weight decay or amsgrad::

        m <- beta1 m + (1 - beta1) g,   v <- beta2 v + (1 - beta2) g^2
        theta <- theta - lr / (1 - beta1^t) * m / (sqrt(v / (1 - beta2^t)) + eps)

    It runs on a torch Adam's own state: the moments and step count are read from
    ``optimizer`` here and written back by :meth:`store`, so what SB3 saves and loads
    stays its optimiser.
    """

    def __init__(self, optimizer: torch.optim.Adam, parameters: list[torch.nn.Parameter]):
        (group,) = optimizer.param_groups
        if group["weight_decay"] or group["amsgrad"] or group["maximize"]:
            raise ValueError("FlatAdam: weight_decay, amsgrad and maximize are not supported")
        if {id(p) for p in group["params"]} != {id(p) for p in parameters}:
            raise ValueError("FlatAdam: the optimiser's parameters are not the model's")
        self.optimizer, self.group, self.parameters = optimizer, group, parameters
        self.values = torch.cat([p.detach().reshape(-1) for p in parameters])
        self.grads = torch.zeros_like(self.values)
        self.exp_avg = torch.zeros_like(self.values)
        self.exp_avg_sq = torch.zeros_like(self.values)
        self._denominator = torch.empty_like(self.values)
        states = [optimizer.state.get(p, {}) for p in parameters]
        steps = {float(state.get("step", 0.0)) for state in states}
        if len(steps) != 1:
            raise ValueError(f"FlatAdam: the parameters' Adam step counts differ: {steps}")
        (self.steps,) = steps
        buffers = (self.values, self.grads, self.exp_avg, self.exp_avg_sq)
        for p, state, value, grad, m, v in zip(
            parameters, states, *map(self._views, buffers), strict=True
        ):
            p.data, p.grad = value, grad
            if state:
                m.copy_(state["exp_avg"])
                v.copy_(state["exp_avg_sq"])

    def _views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """``flat`` cut into the parameters' shapes (views)."""
        sizes = [p.numel() for p in self.parameters]
        return [part.view_as(p) for part, p in zip(flat.split(sizes), self.parameters, strict=True)]

    def clip_grad_norm(self, max_norm: float) -> None:
        """Scale the gradients so that their joint 2-norm is at most ``max_norm``
        (``torch.nn.utils.clip_grad_norm_``: factor ``max_norm / (norm + 1e-6)``, if < 1)."""
        total = torch.linalg.vector_norm(self.grads)
        self.grads.mul_(torch.clamp(max_norm / (total + 1e-6), max=1.0))

    def step(self) -> None:
        """One Adam step at the optimiser's current learning rate."""
        lr, eps = self.group["lr"], self.group["eps"]
        beta1, beta2 = self.group["betas"]
        self.steps += 1.0
        self.exp_avg.lerp_(self.grads, 1.0 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(self.grads, self.grads, value=1.0 - beta2)
        root_correction2 = math.sqrt(1.0 - beta2**self.steps)
        denominator = torch.sqrt(self.exp_avg_sq, out=self._denominator)
        denominator.div_(root_correction2).add_(eps)
        self.values.addcdiv_(self.exp_avg, denominator, value=-lr / (1.0 - beta1**self.steps))

    def store(self) -> None:
        """Write the moments and step count back into the torch optimiser's state."""
        moments = zip(self._views(self.exp_avg), self._views(self.exp_avg_sq), strict=True)
        for p, (m, v) in zip(self.parameters, moments, strict=True):
            state = self.optimizer.state[p]
            if state:
                state["exp_avg"].copy_(m)
                state["exp_avg_sq"].copy_(v)
                state["step"].fill_(self.steps)
            else:
                state["step"] = torch.tensor(self.steps, dtype=torch.float32)
                state["exp_avg"], state["exp_avg_sq"] = m.clone(), v.clone()
