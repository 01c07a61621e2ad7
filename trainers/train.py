"""``srb-train``: PPO (Stable-Baselines3) on an SRBTrack environment, resumable.

Examples::

    srb-train --env SRBTrack-Walk-v0 --total-steps 3e6 --out runs/walk
    srb-train --config configs/walk.toml --out runs/walk
    srb-train --out runs/walk --resume          # after a crash or kill -9
    srb-train --init-from walk --env-kwargs '{"pushes": {}}' --out runs/walk_push

The run directory layout is described in ``trainers.checkpoints``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.atomic import atomic_path, check_writable, remove_partial_files
from srb_env.task.observation import OBS_NAMES
from trainers import rllib_backend
from trainers.callbacks import Curriculum, PeriodicCheckpoint, PeriodicEvaluation, ProgressBar
from trainers.checkpoints import (
    CHECKPOINT_DIR,
    checkpoints_newest_first,
    policy_path_for,
    save_checkpoint,
    save_model,
)
from trainers.config import (
    ConfigError,
    TrainConfig,
)
from trainers.envs import make_training_env
from trainers.lean_ppo import LeanPPO
from trainers.policy import read_policy
from trainers.policy_file import CONSTANT_INPUT_VAR, PolicyFormatError
from trainers.run_lock import run_lock


def new_model(config: TrainConfig, env: VecEnv, run_dir: Path) -> LeanPPO:
    """An untrained PPO for ``config`` on ``env``, logging to ``run_dir / "tb"``."""
    ppo = config.ppo
    layers = [ppo.hidden_units] * ppo.hidden_layers
    return LeanPPO(
        "MlpPolicy",
        env,
        n_steps=config.n_steps_per_env,
        batch_size=ppo.batch_size,
        n_epochs=ppo.n_epochs,
        gamma=ppo.gamma,
        gae_lambda=ppo.gae_lambda,
        clip_range=ppo.clip_range,
        # SB3 evaluates a schedule at progress_remaining = 1 - samples / total_steps (learn
        # is called with the remaining samples and reset_num_timesteps=False).
        learning_rate=(
            ppo.learning_rate
            if ppo.lr_schedule == "constant"
            else LinearSchedule(ppo.learning_rate, 0.0, 1.0)
        ),
        ent_coef=ppo.ent_coef,
        vf_coef=ppo.vf_coef,
        max_grad_norm=ppo.max_grad_norm,
        policy_kwargs={
            "net_arch": {"pi": layers, "vf": layers},
            "activation_fn": torch.nn.Tanh,
            "log_std_init": ppo.log_std_init,
        },
        tensorboard_log=str(run_dir / "tb"),
        seed=config.seed,
        device="cpu",
        verbose=0,
    )


#: An input counts as varied differently by a fine-tune's conditions when its values there
#: spread more than this many of the source's standard deviations about the source's mean
#: (root mean square of the normalised input).
WIDER_SPREAD = 2.0


def inputs_to_reestimate(
    source_mean: np.ndarray, source_var: np.ndarray, observations: np.ndarray
) -> np.ndarray:
    """(n_obs,) True where ``observations`` (n, n_obs), gathered under new conditions,
    spread more than ``WIDER_SPREAD`` source standard deviations about ``source_mean``.

    The source's variance is floored at ``CONSTANT_INPUT_VAR``, so an input the source
    never varied counts as re-estimated only when the new conditions vary it.
    """
    scale = np.sqrt(np.maximum(source_var, CONSTANT_INPUT_VAR))
    rms = np.sqrt(np.mean(np.square((observations - source_mean) / scale), axis=0))
    return rms > WIDER_SPREAD


def _gather_observations(model: PPO, env: VecNormalize, n_steps: int) -> np.ndarray:
    """(n_steps * n_envs, n_obs) raw observations of ``model``'s stochastic policy on
    ``env``, its statistics left as they are."""
    training, env.training = env.training, False
    try:
        obs = env.reset()
        raw = [env.get_original_obs()]
        for _ in range(n_steps - 1):
            action, _ = model.predict(obs, deterministic=False)
            obs, _, _, _ = env.step(action)
            raw.append(env.get_original_obs())
    finally:
        env.training = training
    return np.concatenate(raw)


def start_from_policy(
    model: PPO,
    env: VecEnv,
    name_or_path: str,
    calibration_steps: int,
    trust_pickle: bool = False,
) -> list[int]:
    """Load a trained policy into ``model`` and its observation statistics into ``env``
    (a ``VecNormalize`` when the run normalises). The policy file's whole SB3 policy is
    loaded: the networks, the Gaussian's log std (so ``log_std_init`` does not apply) and
    Adam's state; the learning rate is the run's (PPO sets it before every update).

    The statistics are the source's running ones (not the never-varied rule's ``inf``),
    with their own sample count, so the inputs keep the scale the policy was trained on
    and change as slowly as at the end of the source's training. Counted as a few samples,
    they follow the policy's own rollouts faster than PPO can follow them: a policy
    fine-tuned under its own conditions fell in every episode of its first evaluation
    (docs/training.md, "Starting from a policy"). The inputs the new conditions vary
    more widely (``inputs_to_reestimate``; from the shipped walk: the target heading and
    the feet's lateral offsets under heading commands, the terrain heights on a height
    field, none under pushes) take the mean and variance of ``calibration_steps`` steps
    per env of the loaded policy, run once before training with the statistics frozen
    (those steps are not trained on).

    Args:
        calibration_steps: steps per env of the rollout that re-estimates inputs.
        trust_pickle: also accept an SB3 ``model.zip`` without a policy file (unpickles).

    Returns:
        The indices of the observation entries re-estimated (empty without normalisation).

    Raises:
        ConfigError: no such policy, an untrusted pickle, networks of other shapes, or
            one of the two normalising observations and the other not.
    """
    try:
        contents = read_policy(name_or_path, trust_pickle)
    except (FileNotFoundError, ValueError) as err:  # PolicyFormatError, UntrustedPickleError
        raise ConfigError(f"init_from: {err}") from err
    normalises = isinstance(env, VecNormalize)
    source = contents.normalizer
    if normalises and source is None:
        raise ConfigError(
            f"init_from {name_or_path}: trained without observation normalisation, and this "
            "run normalises observations (normalize_obs)"
        )
    if not normalises and source is not None:
        raise ConfigError(
            f"init_from {name_or_path}: trained on normalised observations, and this run "
            "has normalize_obs off"
        )
    try:
        contents.load_into(model)
    except PolicyFormatError as err:
        raise ConfigError(f"init_from {name_or_path}: {err}") from err
    if not normalises:
        return []
    if source.mean.shape != env.obs_rms.mean.shape:
        raise ConfigError(
            f"init_from {name_or_path}: observation statistics of shape "
            f"{source.mean.shape}, this env's observations {env.obs_rms.mean.shape}"
        )
    env.obs_rms.mean = source.mean.copy()
    env.obs_rms.var = source.training_var.copy()
    env.obs_rms.count = source.count
    observations = _gather_observations(model, env, calibration_steps)
    wider = inputs_to_reestimate(source.mean, source.training_var, observations)
    env.obs_rms.mean[wider] = observations.mean(axis=0)[wider]
    env.obs_rms.var[wider] = observations.var(axis=0)[wider]
    return np.flatnonzero(wider).tolist()


def _resume(config: TrainConfig, env: VecEnv, run_dir: Path) -> tuple[PPO, VecEnv]:
    """The newest checkpoint that loads, on ``env`` (wrapped in its normaliser). A
    checkpoint that does not load is moved aside (``.corrupt``), with a message, and the
    next older one is tried."""
    for ckpt in checkpoints_newest_first(run_dir, config.normalize_obs):
        try:
            venv = env
            if ckpt.vecnormalize_path is not None:
                venv = VecNormalize.load(str(ckpt.vecnormalize_path), env)
            model = LeanPPO.load(ckpt.model_path, env=venv, device="cpu")
        except Exception as err:  # noqa: BLE001  (whatever a damaged file raises)
            aside = ckpt.model_path.with_name(ckpt.model_path.name + ".corrupt")
            ckpt.model_path.rename(aside)
            print(
                f"srb-train: {ckpt.model_path} cannot be loaded ({type(err).__name__}: {err}); "
                f"moved aside to {aside.name}, trying the checkpoint before it",
                file=sys.stderr,
            )
            continue
        model.tensorboard_log = str(run_dir / "tb")
        return model, venv
    raise ConfigError(f"{run_dir}: no checkpoint that loads, nothing to resume from")


def _new_model(
    config: TrainConfig, env: VecEnv, run_dir: Path, trust_pickle: bool
) -> tuple[PPO, VecEnv]:
    """A new model on ``env`` (wrapped in a normaliser when the run normalises), started
    from ``config.init_from`` if given."""
    if config.normalize_obs:
        env = VecNormalize(env, norm_obs=True, norm_reward=False, gamma=config.ppo.gamma)
    model = new_model(config, env, run_dir)
    if config.init_from is not None:
        wider = start_from_policy(
            model, env, config.init_from, config.n_steps_per_env, trust_pickle
        )
        if wider:
            srb = config.env_id.startswith("SRBTrack") and len(OBS_NAMES) == env.obs_rms.mean.size
            names = ", ".join(OBS_NAMES[i] if srb else str(i) for i in wider)
            print(
                f"srb-train: --init-from {config.init_from}: this run's conditions vary "
                f"observations {names} more widely than its training did; their "
                f"statistics are re-estimated from {config.ppo.samples_per_update} samples",
                file=sys.stderr,
            )
    return model, env


def train(
    config: TrainConfig, run_dir: Path, resume: bool = False, trust_pickle: bool = False
) -> Path:
    """Train (or resume) a run in ``run_dir`` with ``config.backend``; returns the final
    policy file's path.

    The run directory is locked while it works (``trainers.run_lock``); the temporary
    files of a killed earlier run there are removed first.

    Args:
        trust_pickle: let ``config.init_from`` be an SB3 model without a policy file.

    Raises:
        ConfigError: starting a new run in a directory that holds one, or resuming a run
            that has no checkpoint.
        RunLockedError: another srb-train works in ``run_dir``.
        NotWritableError: ``run_dir`` (or the reference cache) cannot be written.
    """
    check_writable(run_dir, "--out")
    with run_lock(run_dir):
        for folder in (run_dir, run_dir / CHECKPOINT_DIR):
            for path in remove_partial_files(folder):
                print(f"srb-train: removed {path}, left by a run that was killed", file=sys.stderr)
        has_run = bool(checkpoints_newest_first(run_dir, config.normalize_obs))
        has_run = has_run or rllib_backend.latest_checkpoint(run_dir) is not None
        if resume and not has_run:
            raise ConfigError(f"{run_dir}: no checkpoint to resume from")
        finished = (run_dir / "model.zip").exists() or (run_dir / "policy.json").exists()
        if not resume and (has_run or finished):
            raise ConfigError(
                f"{run_dir}: holds a run already; pass --resume or choose another --out"
            )
        if config.backend == "rllib":
            rllib_backend.import_ray()  # a missing extra is named before any file is written
        with atomic_path(run_dir / "config.json") as tmp:
            tmp.write_text(json.dumps(config.to_dict(), indent=2))
        if config.backend == "rllib":
            rllib_backend.train_rllib(config, run_dir, resume)
        else:
            _train_in(config, run_dir, resume, trust_pickle)
    return policy_path_for(run_dir / "model.zip")


def _curriculum(config: TrainConfig, run_dir: Path) -> Curriculum | None:
    """The run's curriculum callback, starting at ``curriculum.start_level`` or the env's
    ``randomize.level`` (None without a curriculum)."""
    if not config.curriculum.enabled:
        return None
    from srb_env.task.randomize import EpisodeRandomization

    level = config.curriculum.start_level
    if level is None:
        level = EpisodeRandomization.from_config(config.env_kwargs["randomize"]).level
    return Curriculum(run_dir, config.curriculum, level)


def _train_in(config: TrainConfig, run_dir: Path, resume: bool, trust_pickle: bool) -> None:
    torch.set_num_threads(1)  # 2 x 64 MLPs: one thread is fastest, and the envs need the cores
    trained_on = (config.env_id, config.env_kwargs)
    env = make_training_env(config)
    try:  # closes the workers whatever fails, a bad --init-from included
        if resume:
            model, env = _resume(config, env, run_dir)
        else:
            model, env = _new_model(config, env, run_dir, trust_pickle)
        remaining = config.total_steps - model.num_timesteps
        if remaining > 0:
            curriculum = _curriculum(config, run_dir)
            model.learn(
                remaining,
                callback=[
                    ProgressBar(config.total_steps),
                    PeriodicCheckpoint(run_dir, config.checkpoint_every, trained_on),
                    *([] if curriculum is None else [curriculum]),
                    PeriodicEvaluation(
                        run_dir,
                        config.env_id,
                        config.env_kwargs,
                        config.eval_every,
                        config.eval_episodes,
                        config.eval_episode_s,
                        curriculum,
                    ),
                ],
                reset_num_timesteps=False,
                tb_log_name="ppo",
            )
        save_checkpoint(run_dir, model, env, trained_on)
        save_model(model, env, run_dir / "model.zip", trained_on, export=True)
    finally:
        env.close()
