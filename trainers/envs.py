"""Vectorised training environments."""

from __future__ import annotations

import functools
import os
from typing import Any

import gymnasium as gym
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from trainers.batched_vec_env import SB3_INFO_KEYS, BatchedSubprocVecEnv
from trainers.config import ConfigError, TrainConfig

#: The step info keys training reads: SB3's, and the contact QP's fallback flag, which
#: the evaluation callback counts.
TRAINING_INFO_KEYS = (*SB3_INFO_KEYS, "qp_fallback")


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
    except (TypeError, ValueError) as err:  # an unknown keyword, a bad value or file
        raise ConfigError(f"env {env_id!r} with keywords {env_kwargs}: {err}") from err


def make_training_env(config: TrainConfig) -> VecEnv:
    """``config.n_envs`` monitored copies of the env, seeded ``seed + i``, run as
    ``config.vec_env`` says."""
    make_env(config.env_id, config.env_kwargs).close()  # fail here, clearly, not in a worker
    n_workers = min(config.n_workers or os.cpu_count() or 1, config.n_envs)
    vec_env_cls = {
        "batched": functools.partial(
            BatchedSubprocVecEnv,
            n_workers=n_workers,
            info_keys=TRAINING_INFO_KEYS,
            in_process=True,
        ),
        "subproc": SubprocVecEnv,
        "dummy": DummyVecEnv,
    }[config.vec_env]
    return make_vec_env(
        functools.partial(make_env, config.env_id, config.env_kwargs),
        n_envs=config.n_envs,
        seed=config.seed,
        vec_env_cls=vec_env_cls,
    )
