"""Vectorised training environments."""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from trainers.config import ConfigError


def make_env(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """``gym.make`` after importing ``srb_env`` (which registers the SRBTrack ids).

    A module-level function, so that subprocess workers can unpickle it.
    """
    import srb_env  # noqa: F401  (registers the environments)

    try:
        return gym.make(env_id, **env_kwargs)
    except gym.error.Error as err:
        ids = sorted(k for k in gym.registry if k.startswith("SRBTrack"))
        raise ConfigError(f"env {env_id!r}: {err} (SRBTrack ids: {ids})") from err


def make_training_env(env_id: str, env_kwargs: dict[str, Any], n_envs: int, seed: int) -> VecEnv:
    """``n_envs`` monitored copies of the env, seeded ``seed + i``; one process each if > 1."""
    make_env(env_id, env_kwargs).close()  # fail here, clearly, rather than in a worker
    return make_vec_env(
        functools.partial(make_env, env_id, env_kwargs),
        n_envs=n_envs,
        seed=seed,
        vec_env_cls=SubprocVecEnv if n_envs > 1 else DummyVecEnv,
    )
