"""``srb-train``: PPO (Stable-Baselines3) on an SRBTrack environment, resumable.

Examples::

    srb-train --env SRBTrack-Walk-v0 --total-steps 3e6 --out runs/walk
    srb-train --config configs/walk.toml --out runs/walk
    srb-train --out runs/walk --resume          # after a crash or kill -9
    srb-train --init-from walk --env-kwargs '{"pushes": {}}' --out runs/walk_push

The run directory layout is described in ``trainers.checkpoints``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.atomic import atomic_path
from trainers.callbacks import PeriodicCheckpoint, PeriodicEvaluation, ProgressBar
from trainers.checkpoints import (
    Checkpoint,
    latest_checkpoint,
    load_normalizer,
    save_checkpoint,
    save_model,
    vecnormalize_path_for,
)
from trainers.config import (
    VEC_ENV_KINDS,
    ConfigError,
    PpoConfig,
    TrainConfig,
    config_from_dict,
    load_config_file,
)
from trainers.envs import make_training_env
from trainers.policy import resolve_policy


def new_model(config: TrainConfig, env: VecEnv, run_dir: Path) -> PPO:
    """An untrained PPO for ``config`` on ``env``, logging to ``run_dir / "tb"``."""
    ppo = config.ppo
    layers = [ppo.hidden_units] * ppo.hidden_layers
    return PPO(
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


def start_from_policy(model: PPO, env: VecEnv, name_or_path: str, statistics_weight: float) -> None:
    """Load a trained policy into ``model`` and its observation statistics into ``env``
    (a ``VecNormalize`` when the run normalises). The whole SB3 policy is loaded: the
    networks, the Gaussian's log std (so ``log_std_init`` does not apply) and Adam's
    state; the learning rate is the run's (PPO sets it before every update).

    The statistics count as ``statistics_weight`` samples, not the millions they were
    averaged over: inputs that the source's training barely varied (on flat ground the
    body's roll and pitch, std ~2e-3, and the target heading) are then re-estimated
    within a few updates of the new conditions, instead of sitting at the clip value.

    Raises:
        ConfigError: no such policy, networks of other shapes, or one of the two
            normalising observations and the other not.
    """
    try:
        model_path = resolve_policy(name_or_path)
    except FileNotFoundError as err:
        raise ConfigError(f"init_from: {err}") from err
    stats_path = vecnormalize_path_for(model_path)
    normalises = isinstance(env, VecNormalize)
    if normalises and not stats_path.is_file():
        raise ConfigError(
            f"init_from {model_path}: no {stats_path.name} beside it, and this run "
            "normalises observations (normalize_obs)"
        )
    if not normalises and stats_path.is_file():
        raise ConfigError(
            f"init_from {model_path}: trained on normalised observations, and this run "
            "has normalize_obs off"
        )
    try:
        model.set_parameters(str(model_path), exact_match=True, device="cpu")
    except (RuntimeError, ValueError) as err:  # torch's size mismatch, SB3's missing keys
        raise ConfigError(f"init_from {model_path}: its network does not fit: {err}") from err
    if normalises:
        obs_rms = load_normalizer(stats_path).obs_rms
        if obs_rms.mean.shape != env.obs_rms.mean.shape:
            raise ConfigError(
                f"init_from {stats_path}: observation statistics of shape "
                f"{obs_rms.mean.shape}, this env's observations {env.obs_rms.mean.shape}"
            )
        obs_rms.count = min(obs_rms.count, statistics_weight)
        env.obs_rms = obs_rms


def _model_and_env(
    config: TrainConfig, env: VecEnv, checkpoint: Checkpoint | None, run_dir: Path
) -> tuple[PPO, VecEnv]:
    """The model to train on ``env`` (wrapped in its normaliser): the checkpoint's, or a
    new one, started from ``config.init_from`` if given."""
    if checkpoint is not None:
        if checkpoint.vecnormalize_path is not None:
            env = VecNormalize.load(str(checkpoint.vecnormalize_path), env)
        model = PPO.load(checkpoint.model_path, env=env, device="cpu")
        model.tensorboard_log = str(run_dir / "tb")
        return model, env
    if config.normalize_obs:
        env = VecNormalize(env, norm_obs=True, norm_reward=False, gamma=config.ppo.gamma)
    model = new_model(config, env, run_dir)
    if config.init_from is not None:
        start_from_policy(model, env, config.init_from, config.ppo.samples_per_update)
    return model, env


def train(config: TrainConfig, run_dir: Path, resume: bool = False) -> Path:
    """Train (or resume) a run in ``run_dir``; returns the final model's path.

    Raises:
        ConfigError: starting a new run in a directory that holds one, or resuming a run
            that has no checkpoint.
    """
    checkpoint = latest_checkpoint(run_dir)
    if resume and checkpoint is None:
        raise ConfigError(f"{run_dir}: no checkpoint to resume from")
    if not resume and (checkpoint is not None or (run_dir / "model.zip").exists()):
        raise ConfigError(f"{run_dir}: holds a run already; pass --resume or choose another --out")
    with atomic_path(run_dir / "config.json") as tmp:
        tmp.write_text(json.dumps(config.to_dict(), indent=2))

    torch.set_num_threads(1)  # 2 x 64 MLPs: one thread is fastest, and the envs need the cores
    env = make_training_env(config)
    try:  # closes the workers whatever fails, a bad --init-from included
        model, env = _model_and_env(config, env, checkpoint, run_dir)
        remaining = config.total_steps - model.num_timesteps
        if remaining > 0:
            model.learn(
                remaining,
                callback=[
                    ProgressBar(config.total_steps),
                    PeriodicCheckpoint(run_dir, config.checkpoint_every),
                    PeriodicEvaluation(
                        run_dir,
                        config.env_id,
                        config.env_kwargs,
                        config.eval_every,
                        config.eval_episodes,
                        config.eval_episode_s,
                    ),
                ],
                reset_num_timesteps=False,
                tb_log_name="ppo",
            )
        save_checkpoint(run_dir, model, env)
        save_model(model, env, run_dir / "model.zip", run_dir / "vecnormalize.pkl")
    finally:
        env.close()
    return run_dir / "model.zip"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srb-train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, help="TOML or JSON file of TrainConfig fields")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    parser.add_argument("--env", dest="env_id", help="Gymnasium id (default SRBTrack-Walk-v0)")
    parser.add_argument(
        "--env-kwargs", type=json.loads, help='JSON object, e.g. \'{"terrain": "flat"}\''
    )
    for name in (
        "n_envs",
        "n_workers",
        "seed",
        "total_steps",
        "checkpoint_every",
        "eval_every",
        "eval_episodes",
    ):
        parser.add_argument(_flag(name), dest=name, type=lambda s: int(float(s)))
    parser.add_argument("--vec-env", dest="vec_env", choices=VEC_ENV_KINDS)
    parser.add_argument("--eval-episode-s", dest="eval_episode_s", type=float)
    parser.add_argument(
        "--init-from",
        dest="init_from",
        help="start from this policy's weights and statistics (shipped name or run dir)",
    )
    for f in dataclasses.fields(PpoConfig):
        kind = type(f.default)
        parser.add_argument(
            _flag(f.name),
            dest=f"ppo.{f.name}",
            type=kind,
            help=f"PPO {f.name} (default {f.default})",
        )
    return parser


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The config file (or a resumed run's saved config, or the defaults) plus flags."""
    saved = args.out / "config.json"
    if args.config is not None:
        config = load_config_file(args.config)
    elif args.resume and saved.is_file():
        config = config_from_dict(json.loads(saved.read_text()), str(saved))
    else:
        config = TrainConfig()
    if args.resume and args.init_from is not None:
        raise ConfigError(
            "--init-from starts a new run; --resume continues one from its checkpoint"
        )
    skip = {"config", "out", "resume"}
    changes = {k: v for k, v in vars(args).items() if k not in skip and v is not None}
    return config.replace(**changes) if changes else config


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        config = config_from_args(args)
        path = train(config, args.out, resume=args.resume)
    except (ConfigError, FileNotFoundError) as err:
        print(f"srb-train: {err}", file=sys.stderr)
        return 2
    print(f"model: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
