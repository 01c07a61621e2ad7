"""``srb-train --backend rllib``: PPO on Ray RLlib's env runners, on this machine or a cluster.

The same env (registered with ``ray.tune.registry.register_env`` from the Gymnasium id
and keywords), networks (separate policy and value MLPs, 2 x 64 tanh, a
state-independent log std: supplement 5), observation normalisation (RLlib's
``MeanStdFilter`` connector, merged over the env runners after every update) and PPO
settings (``TrainConfig.ppo``) as the SB3 backend; docs/scale-out.md lists what RLlib
does otherwise. Needs the ``ray`` extra (``pip install "srb-track[ray]"``).

Run directory (beside ``config.json`` and ``eval.csv``, as in ``trainers.checkpoints``)::

    rllib/<steps>/                Ray's checkpoints (``Algorithm.save_to_path``): what
                                  ``--resume`` reads; Ray pickles part of them
    rllib/latest.json             {"steps", "checkpoint"}: written last
    checkpoints/policy_<steps>.*  the policy file at each checkpoint
    policy.json, policy.npz       the final policy, read by srb-eval (no pickle)

Each checkpoint is written to a temporary folder and renamed, so a run killed at any
instant resumes from a whole one.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from srb_env.atomic import PARTIAL_MARK, atomic_path
from trainers.callbacks import evaluation_summary, write_eval_csv
from trainers.checkpoints import CHECKPOINT_DIR, KEEP_CHECKPOINTS
from trainers.config import ConfigError, TrainConfig
from trainers.envs import make_env
from trainers.eval_csv import read_eval_rows
from trainers.policy import Policy
from trainers.policy_file import CONSTANT_INPUT_VAR, ObsNormalizer, PolicyFile, write_policy_file

#: The name the env is registered under with Ray (its keywords travel in env_config).
RAY_ENV_NAME = "srb-track"
RAY_CHECKPOINT_DIR = "rllib"
MODULE_ID = "default_policy"
#: RLlib's MeanStdFilter divides by ``std + SMALL_NUMBER`` (ray.rllib.utils.numpy).
RLLIB_STD_EPSILON = 1e-6
#: Where the state of the connector and of the learner's module lie in the Algorithm's.
FILTER_STATE = "env_runner/env_to_module_connector"
MODULE_STATE = f"learner_group/learner/rl_module/{MODULE_ID}"


def import_ray():
    """The ``ray`` module, or a ConfigError saying how to install it."""
    try:
        import ray
        import ray.rllib
    except ImportError as err:
        raise ConfigError(
            f"backend = 'rllib' needs Ray RLlib ({err}): pip install 'srb-track[ray]'"
        ) from err
    return ray


def ray_env(env_config: dict[str, Any]):
    """The env Ray's env runners step: ``env_config`` holds the Gymnasium id and keywords."""
    return make_env(env_config["env_id"], dict(env_config["env_kwargs"]))


def env_runner_count(config: TrainConfig) -> int:
    """``config.env_runners``, 0 meaning one per core of this machine."""
    return config.env_runners or os.cpu_count() or 1


def algorithm_config(config: TrainConfig):
    """RLlib's ``PPOConfig`` for ``config``: the SB3 backend's networks and PPO settings.

    Departures RLlib has no switch for are in docs/scale-out.md (advantages
    standardised over the whole batch, RLlib's weight initialisation).
    """
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.connectors.env_to_module import MeanStdFilter
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    ppo, runners = config.ppo, env_runner_count(config)
    if config.n_envs % runners:
        raise ConfigError(
            f"n_envs = {config.n_envs} must be a multiple of env_runners = {runners} "
            "(the envs are shared out evenly)"
        )
    lr = ppo.learning_rate
    if ppo.lr_schedule == "linear":  # piecewise linear in sampled steps, as SB3's schedule
        lr = [[0, ppo.learning_rate], [config.total_steps, 0.0]]
    filters = None
    if config.normalize_obs:  # clip 10, as VecNormalize's clip_obs

        def filters(env, spaces, device):
            return MeanStdFilter(clip_by_value=10.0)

    layers = [ppo.hidden_units] * ppo.hidden_layers
    return (
        PPOConfig()
        .environment(
            RAY_ENV_NAME,
            env_config={"env_id": config.env_id, "env_kwargs": config.env_kwargs},
            # SB3's handling: the Gaussian's sample is stored, the env gets it clipped.
            normalize_actions=False,
            clip_actions=True,
        )
        .framework("torch")
        .env_runners(
            num_env_runners=runners,
            num_envs_per_env_runner=config.n_envs // runners,
            rollout_fragment_length="auto",  # samples_per_update / n_envs steps per env
            env_to_module_connector=filters,
        )
        .training(
            gamma=ppo.gamma,
            lambda_=ppo.gae_lambda,
            clip_param=ppo.clip_range,
            lr=lr,
            entropy_coeff=ppo.ent_coef,
            vf_loss_coeff=ppo.vf_coef,
            grad_clip=ppo.max_grad_norm,
            grad_clip_by="global_norm",
            num_epochs=ppo.n_epochs,
            minibatch_size=ppo.batch_size,
            train_batch_size_per_learner=ppo.samples_per_update,
            use_kl_loss=False,  # SB3's PPO: the clip alone
            vf_clip_param=float("inf"),  # SB3's clip_range_vf = None
        )
        .rl_module(
            model_config=DefaultModelConfig(
                fcnet_hiddens=layers,
                fcnet_activation="tanh",
                vf_share_layers=False,
                free_log_std=True,  # a state-independent log std, as SB3's MlpPolicy
            )
        )
        .debugging(seed=config.seed)
    )


def sb3_params(weights: dict[str, Any], hidden_layers: int) -> dict[str, np.ndarray]:
    """The policy file's parameters (SB3 ``MlpPolicy`` names) of RLlib's default PPO
    module's ``state_dict`` (separate actor and critic encoders, linear heads).

    Raises:
        ConfigError: a module of another layout.
    """
    names = {"pi.log_std": "log_std", "pi.net.mlp.0": "action_net", "vf.net.mlp.0": "value_net"}
    for i in range(hidden_layers):
        names[f"encoder.actor_encoder.net.mlp.{2 * i}"] = f"mlp_extractor.policy_net.{2 * i}"
        names[f"encoder.critic_encoder.net.mlp.{2 * i}"] = f"mlp_extractor.value_net.{2 * i}"
    params = {}
    for ours, theirs in names.items():
        suffixes = ("",) if ours == "pi.log_std" else (".weight", ".bias")
        for suffix in suffixes:
            if ours + suffix not in weights:
                raise ConfigError(f"RLlib module: no parameter {ours + suffix!r} ({list(weights)})")
            value = weights[ours + suffix]
            value = value.detach().cpu().numpy() if torch.is_tensor(value) else value
            params[theirs + suffix] = np.array(value, dtype=np.float32)
    return params


def normalizer_of(filter_state: dict[str, Any]) -> ObsNormalizer:
    """The policy file's normaliser of a ``MeanStdFilter``'s state.

    RLlib computes ``clip((obs - mean) / (std + 1e-6), -clip, clip)`` with the sample
    std; the policy file's ``(obs - mean) / sqrt(var + epsilon)`` is the same with
    ``var = (std + 1e-6)^2`` and ``epsilon = 0``, and the never-varied rule
    (``CONSTANT_INPUT_VAR``) on the training variance ``std^2``.
    """
    from ray.rllib.utils.filter import RunningStat

    (agent,) = filter_state["MeanStdFilter"].values()
    (stats,) = [RunningStat.from_state(s) for s in agent["running_stats"]]
    std = stats.std  # float32, as RLlib divides by it
    denominator = (std + RLLIB_STD_EPSILON).astype(np.float64)
    training_var = std.astype(np.float64) ** 2
    return ObsNormalizer(
        mean=np.array(stats.mean, dtype=np.float64),
        var=np.where(training_var < CONSTANT_INPUT_VAR, np.inf, denominator**2),
        training_var=training_var,
        count=float(stats.n),
        epsilon=0.0,
        clip_obs=float(agent["clip_by_value"]),
    )


def export_policy(algo, config: TrainConfig, samples: int) -> PolicyFile:
    """The policy file's contents of a trained RLlib PPO (weights, no Adam state)."""
    parts = [MODULE_STATE] + ([FILTER_STATE] if config.normalize_obs else [])
    state = algo.get_state(components=parts)
    weights = state["learner_group"]["learner"]["rl_module"][MODULE_ID]
    space = algo.env_runner.env.single_action_space if algo.env_runner.env else None
    if space is None:  # an env runner without envs (remote ones sample)
        space = algo.get_module().action_space
    layers = [config.ppo.hidden_units] * config.ppo.hidden_layers
    return PolicyFile(
        env_id=config.env_id,
        env_kwargs=dict(config.env_kwargs),
        samples=int(samples),
        policy_hidden=tuple(layers),
        value_hidden=tuple(layers),
        params=sb3_params(weights, config.ppo.hidden_layers),
        action_low=np.array(space.low, dtype=np.float32),
        action_high=np.array(space.high, dtype=np.float32),
        normalizer=normalizer_of(state["env_runner"]["env_to_module_connector"])
        if config.normalize_obs
        else None,
        adam=None,
    )


# ---------------------------------------------------------------------------- checkpoints


def latest_checkpoint(run_dir: Path) -> tuple[int, Path] | None:
    """(samples, folder) of the newest whole Ray checkpoint of a run, or None."""
    pointer = run_dir / RAY_CHECKPOINT_DIR / "latest.json"
    if not pointer.is_file():
        return None
    data = json.loads(pointer.read_text())
    return int(data["steps"]), pointer.parent / data["checkpoint"]


def save_checkpoint(algo, config: TrainConfig, run_dir: Path, samples: int) -> PolicyFile:
    """A Ray checkpoint and its policy file at ``samples``; the newest few are kept."""
    folder = run_dir / RAY_CHECKPOINT_DIR
    name = f"{samples:010d}"
    final, tmp = folder / name, folder / f".{name}{PARTIAL_MARK}{os.getpid()}"
    algo.save_to_path(str(tmp))
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    contents = export_policy(algo, config, samples)
    write_policy_file(run_dir / CHECKPOINT_DIR / f"policy_{name}.json", contents)
    with atomic_path(folder / "latest.json") as pointer:
        pointer.write_text(json.dumps({"steps": samples, "checkpoint": name}))
    for old in sorted(p for p in folder.iterdir() if p.is_dir() and p.name.isdigit())[
        :-KEEP_CHECKPOINTS
    ]:
        shutil.rmtree(old)
        for suffix in (".json", ".npz"):
            (run_dir / CHECKPOINT_DIR / f"policy_{old.name}{suffix}").unlink(missing_ok=True)
    return contents


def _remove_partial_checkpoints(run_dir: Path) -> None:
    for path in sorted((run_dir / RAY_CHECKPOINT_DIR).glob(f".*{PARTIAL_MARK}*")):
        print(f"srb-train: removed {path}, left by a run that was killed", file=sys.stderr)
        shutil.rmtree(path, ignore_errors=True)


# ---------------------------------------------------------------------------- training


def start_ray(config: TrainConfig) -> None:
    """Join ``config.ray_address``, or start a Ray of this process's own on the loopback
    address with a CPU per env runner (more than the cores: they then share them)."""
    ray = import_ray()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if config.ray_address is not None:
        ray.init(address=config.ray_address)
    else:
        # Ray runs its workers (the env runners) at nice +15 by default: on a machine
        # shared with other jobs they then get a few per cent of a core, not their share
        # (measured here: 10% of a core each at load average 17). Ours run at this
        # process's priority.
        os.environ.setdefault("RAY_worker_niceness", "0")
        ray.init(
            num_cpus=max(os.cpu_count() or 1, env_runner_count(config)),
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
        )


def train_rllib(config: TrainConfig, run_dir: Path, resume: bool) -> None:
    """Train (or resume) ``config`` with RLlib in ``run_dir`` (locked by the caller):
    checkpoints and evaluations every ``checkpoint_every`` / ``eval_every`` samples,
    the final policy file ``policy.json`` at the end."""
    ray = import_ray()
    from ray.tune.registry import register_env

    torch.set_num_threads(1)  # 2 x 64 MLPs: one thread is fastest, the runners need the cores
    make_env(config.env_id, config.env_kwargs).close()  # fail here, clearly
    (run_dir / RAY_CHECKPOINT_DIR).mkdir(exist_ok=True)
    (run_dir / CHECKPOINT_DIR).mkdir(exist_ok=True)
    _remove_partial_checkpoints(run_dir)
    start_ray(config)
    try:
        register_env(RAY_ENV_NAME, ray_env)
        algo = algorithm_config(config).build_algo()
        samples, rows = 0, []
        if resume:
            samples, folder = latest_checkpoint(run_dir)
            algo.restore_from_path(str(folder))
            if (run_dir / "eval.csv").is_file():
                eval_rows = read_eval_rows(run_dir / "eval.csv")
                rows = [r for r in eval_rows if int(r["samples"]) <= samples]
        _loop(algo, config, run_dir, samples, rows)
        algo.stop()
    finally:
        ray.shutdown()


def _loop(algo, config: TrainConfig, run_dir: Path, samples: int, rows: list[dict]) -> None:
    """``algo.train()`` until ``config.total_steps`` samples, with checkpoints,
    evaluations (``eval.csv``, training wall time without the evaluations) and a bar."""
    eval_kwargs = {**config.env_kwargs, "episode_s": config.eval_episode_s}
    next_checkpoint = (samples // config.checkpoint_every + 1) * config.checkpoint_every
    next_eval = (samples // config.eval_every + 1) * config.eval_every
    clock_origin = time.monotonic() - float(rows[-1]["wall_s"] if rows else 0.0)
    bar = tqdm(total=config.total_steps, initial=samples, unit="step", unit_scale=True)
    contents = None
    while samples < config.total_steps:
        result = algo.train()
        done = int(result["num_env_steps_sampled_lifetime"])
        bar.update(done - samples)
        samples = done
        runners = result.get("env_runners", {})
        if "episode_len_mean" in runners:
            bar.set_postfix(
                ep_len=f"{runners['episode_len_mean']:.0f}",
                ep_ret=f"{runners['episode_return_mean']:.1f}",
            )
        if samples >= next_checkpoint or samples >= config.total_steps:
            contents = save_checkpoint(algo, config, run_dir, samples)
            next_checkpoint = (samples // config.checkpoint_every + 1) * config.checkpoint_every
        if samples >= next_eval:
            started = time.monotonic()
            contents = contents if contents and contents.samples == samples else None
            contents = contents or export_policy(algo, config, samples)
            policy = Policy.of_file("training", contents)
            summary = evaluation_summary(policy, config.env_id, eval_kwargs, config.eval_episodes)
            rows.append({"samples": samples, "wall_s": started - clock_origin, **summary})
            write_eval_csv(run_dir / "eval.csv", rows)
            clock_origin += time.monotonic() - started  # evaluation is not training time
            next_eval = (samples // config.eval_every + 1) * config.eval_every
    bar.close()
    if contents is None or contents.samples != samples:
        contents = save_checkpoint(algo, config, run_dir, samples)
    write_policy_file(run_dir / "policy.json", contents)
