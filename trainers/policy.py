"""Trained policies as plain ``obs -> action`` callables, found by name or path.

A policy is a run directory (or a shipped one under ``assets/policies/<name>/``)
holding ``model.zip`` (SB3 PPO) and, when training normalised observations,
``vecnormalize.pkl``. ``"zero"`` names the built-in policy that always acts 0 (the
reference tracked by the PD law and the foot offsets alone): a baseline.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

#: Shipped policies: ``assets/policies/<name>/model.zip``.
POLICY_DIR = Path(__file__).resolve().parents[1] / "assets" / "policies"
ZERO_POLICY = "zero"


class Policy:
    """Deterministic action of a PPO policy (or of the zero policy when ``model`` is None).

    Args:
        name: what to call it (stored in rollout files and reports).
        model: the SB3 model, or None for the zero policy.
        normalizer: anything with ``normalize_obs`` (a ``VecNormalize``), or None.
    """

    def __init__(self, name: str, model: PPO | None = None, normalizer: Any = None):
        self.name, self.model, self._normalizer = name, model, normalizer

    @classmethod
    def load(cls, name_or_path: str | Path) -> Policy:
        """``"zero"``, a shipped policy's name, a run directory, or a ``model.zip`` path
        (its ``vecnormalize.pkl`` sibling is used if present).

        Raises:
            FileNotFoundError: nothing of that name; the message lists the shipped policies.
        """
        name = str(name_or_path)
        if name == ZERO_POLICY:
            return cls(name)
        model_path = resolve_policy(name_or_path)
        normalizer = None
        stats = model_path.with_name("vecnormalize.pkl")
        if stats.is_file():
            with stats.open("rb") as f:
                normalizer = pickle.load(f)  # a VecNormalize without its venv
            normalizer.training = False
        return cls(name, PPO.load(model_path, device="cpu"), normalizer)

    @classmethod
    def from_model(cls, model: PPO, env: VecEnv) -> Policy:
        """The policy being trained, normalising as ``env`` does now (if it does)."""
        normalizer = env if isinstance(env, VecNormalize) else None
        return cls("training", model, normalizer)

    def __call__(self, obs: np.ndarray, action_dim: int) -> np.ndarray:
        """Action (float32) for one observation."""
        if self.model is None:
            return np.zeros(action_dim, dtype=np.float32)
        if self._normalizer is not None:
            obs = self._normalizer.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        return action.astype(np.float32)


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
