"""Convert an SB3 policy (``model.zip`` + ``vecnormalize.pkl``) to a policy file.

    srb-export-policy runs/old_walk --trust-pickle
    srb-export-policy runs/x/checkpoints/model_0000500000.zip --trust-pickle

Writes ``policy.json`` + ``policy.npz`` beside the model (``policy_<steps>.*`` beside a
checkpoint), which ``srb-eval`` and the other commands then read without unpickling;
with ``--sb3-export`` it also rewrites ``vecnormalize.pkl`` with the policy file's
statistics (the never-varied rule), so that plain SB3 gives the same actions. Reading
the SB3 files unpickles them, so the command wants ``--trust-pickle``: run it only on
files whose source you trust. The shipped policies were converted with it.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from trainers.checkpoints import (
    load_normalizer,
    policy_path_for,
    run_config_path_for,
    vecnormalize_path_for,
)
from trainers.config import ConfigError, config_from_dict
from trainers.envs import make_env
from trainers.policy import DEFAULT_ENV_ID
from trainers.policy_file import PolicyFile, write_policy_file


def read_sb3_policy(model_path: Path) -> PolicyFile:
    """The policy of an SB3 model file, its normaliser and its run's ``config.json``.
    This unpickles both SB3 files: only for trusted files.

    Raises:
        ConfigError: the run normalised observations (or there is no config saying it did
            not) and the normaliser file is missing, or the config cannot be read.
    """
    config_path = run_config_path_for(model_path)
    config = None
    if config_path.is_file():
        try:
            config = config_from_dict(json.loads(config_path.read_text()), str(config_path))
        except json.JSONDecodeError as err:
            raise ConfigError(f"{config_path}: cannot parse ({err})") from err
    stats_path = vecnormalize_path_for(model_path)
    normalizer = None
    if stats_path.is_file():
        normalizer = load_normalizer(stats_path)
    elif config is None or config.normalize_obs:
        said = f"{config_path} says normalize_obs = true" if config else f"no {config_path}"
        raise ConfigError(
            f"{model_path}: its observation normaliser {stats_path.name} is missing ({said});"
            " on raw observations the policy would act on inputs it never saw. Restore the "
            "file, or, if it was trained without normalisation, say so in the run's "
            "config.json (normalize_obs = false)"
        )
    model = PPO.load(model_path, device="cpu")
    env_id, env_kwargs = (config.env_id, config.env_kwargs) if config else (DEFAULT_ENV_ID, {})
    return PolicyFile.of_model(model, normalizer, env_id, env_kwargs)


def export_policy(model_path: Path, sb3_export: bool = False) -> Path:
    """Write the policy file of an SB3 model beside it (unpickles: trusted files only);
    with ``sb3_export``, also rewrite its normaliser with the policy file's statistics.
    Returns the policy file's path."""
    contents = read_sb3_policy(model_path)
    path = write_policy_file(policy_path_for(model_path), contents)
    stats_path = vecnormalize_path_for(model_path)
    if sb3_export and contents.normalizer is not None:
        # An SB3 normaliser saves only with its venv attached (VecNormalize.load).
        venv = DummyVecEnv([functools.partial(make_env, contents.env_id, contents.env_kwargs)])
        try:
            vec_normalize = VecNormalize.load(str(stats_path), venv)
            contents.normalizer.save_into_vec_normalize(vec_normalize, stats_path)
        finally:
            venv.close()
    return path
