"""Trained policies as plain ``obs -> action`` callables, found by name or path.

A policy is a run directory (or a shipped one under ``assets/policies/<name>/``)
holding ``model.zip`` (SB3 PPO) and, when training normalised observations,
``vecnormalize.pkl``. ``"zero"`` names the built-in policy that always acts 0 (the
reference tracked by the PD law and the foot offsets alone): a baseline.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.locations import policies_dir
from trainers.checkpoints import load_normalizer, vecnormalize_path_for

#: Shipped policies: ``assets/policies/<name>/model.zip`` (package data when installed).
POLICY_DIR = policies_dir()
ZERO_POLICY = "zero"
#: The env of policies that do not say where they were trained (the zero policy).
DEFAULT_ENV_ID = "SRBTrack-Walk-v0"
#: Training variance below which an observation entry counts as constant (never varied):
#: (1 mm)^2 for a height; VecNormalize starts its variance at 1 and averages it down.
CONSTANT_INPUT_VAR = 1e-6


class Policy:
    """Deterministic action of a PPO policy (or of the zero policy when ``model`` is None).

    Args:
        name: what to call it (stored in rollout files and reports).
        model: the SB3 model, or None for the zero policy.
        normalizer: anything with ``normalize_obs`` (a ``VecNormalize``), or None.
        trained_on: (env id, env keywords) of its training run, when known.
    """

    def __init__(
        self,
        name: str,
        model: PPO | None = None,
        normalizer: Any = None,
        trained_on: tuple[str, dict[str, Any]] | None = None,
    ):
        self.name, self.model, self.trained_on = name, model, trained_on
        self._actor = None if model is None else _NumpyActor(model)
        self._obs_scale = None
        if normalizer is not None:  # VecNormalize: (obs - mean) / sqrt(var + eps), clipped
            rms = normalizer.obs_rms
            inv_std = 1.0 / np.sqrt(rms.var + normalizer.epsilon)
            # An input that never varied in training (the terrain samples of a policy
            # trained on flat ground) is held at its training mean: the division by
            # sqrt(eps) = 1e-4 would turn a 5 cm bump into the clip value, read by
            # weights that never trained (their input was always 0).
            inv_std[rms.var < CONSTANT_INPUT_VAR] = 0.0
            self._obs_scale = (rms.mean.copy(), inv_std, normalizer.clip_obs)

    @classmethod
    def load(cls, name_or_path: str | Path) -> Policy:
        """``"zero"``, a shipped policy's name, a run directory, or a ``model.zip`` path
        (its normaliser beside it is used if present: ``vecnormalize.pkl``, or a
        checkpoint's ``vecnormalize_<steps>.pkl``).

        Raises:
            FileNotFoundError: nothing of that name; the message lists the shipped policies.
        """
        name = str(name_or_path)
        if name == ZERO_POLICY:
            return cls(name)
        model_path = resolve_policy(name_or_path)
        normalizer = None
        stats = vecnormalize_path_for(model_path)
        if stats.is_file():
            normalizer = load_normalizer(stats)
            normalizer.training = False
        trained_on = None
        config = model_path.with_name("config.json")
        if config.is_file():
            saved = json.loads(config.read_text())
            trained_on = (saved["env_id"], saved.get("env_kwargs", {}))
        return cls(name, PPO.load(model_path, device="cpu"), normalizer, trained_on)

    def env_for(self, env_id: str | None, env_kwargs: dict[str, Any]) -> tuple[str, dict[str, Any]]:
        """The env to run it on: ``env_id`` or the one it was trained on (or the walk), with
        its training keywords (when the env is its training env) updated by ``env_kwargs``."""
        trained_id, trained_kwargs = self.trained_on or (DEFAULT_ENV_ID, {})
        chosen = env_id or trained_id
        base = trained_kwargs if chosen == trained_id else {}
        return chosen, {**base, **env_kwargs}

    @classmethod
    def from_model(cls, model: PPO, env: VecEnv) -> Policy:
        """The policy being trained, normalising as ``env`` does now (if it does)."""
        normalizer = env if isinstance(env, VecNormalize) else None
        return cls("training", model, normalizer)

    def __call__(self, obs: np.ndarray, action_dim: int) -> np.ndarray:
        """Action (float32) for one observation."""
        if self._actor is None:
            return np.zeros(action_dim, dtype=np.float32)
        if self._obs_scale is not None:
            mean, inv_std, clip = self._obs_scale
            obs = np.clip((obs - mean) * inv_std, -clip, clip)
        return self._actor(obs).astype(np.float32)


class _NumpyActor:
    """The deterministic action of an SB3 ``MlpPolicy`` with tanh layers, in numpy.

    The Gaussian's mean through the policy MLP and ``action_net``, clipped to the action
    space as ``PPO.predict`` does; a snapshot of the weights when built. It computes what
    ``model.predict(obs, deterministic=True)`` does (tested) in about a tenth of the time
    here, which is what the runtime figures of the paper's Table 1 measure.
    """

    def __init__(self, model: PPO):
        policy = model.policy
        modules = list(policy.mlp_extractor.policy_net) + [policy.action_net]
        linear = [m for m in modules if isinstance(m, torch.nn.Linear)]
        others = [m for m in modules if not isinstance(m, torch.nn.Linear | torch.nn.Tanh)]
        if others or len(modules) != 2 * len(linear) - 1:
            raise ValueError(f"policy MLP must be Linear/Tanh layers, got {modules}")
        self.layers = [
            (m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy()) for m in linear
        ]
        self.low, self.high = model.action_space.low, model.action_space.high

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        for weight, bias in self.layers[:-1]:
            x = np.tanh(x @ weight + bias)
        weight, bias = self.layers[-1]
        return np.clip(x @ weight + bias, self.low, self.high)


def shipped_policies() -> list[str]:
    """Names of the policies under ``assets/policies``."""
    return sorted(p.parent.name for p in POLICY_DIR.glob("*/model.zip"))


def resolve_policy(name_or_path: str | Path) -> Path:
    """The ``model.zip`` of a shipped policy name, a run directory or a model path."""
    candidates = [
        Path(name_or_path),
        Path(name_or_path) / "model.zip",
        POLICY_DIR / str(name_or_path) / "model.zip",
    ]
    for path in candidates:
        if path.is_file() and path.suffix == ".zip":
            return path
    raise FileNotFoundError(
        f"policy {str(name_or_path)!r}: no model.zip there; shipped policies: "
        f"{shipped_policies()} (or {ZERO_POLICY!r}, or a run directory)"
    )
