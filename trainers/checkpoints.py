"""Checkpoints of a training run: model, observation normaliser and step count, written atomically.

Layout of a run directory::

    config.json                   the run's full configuration
    checkpoints/model_<steps>.zip the PPO model (SB3 format, holds num_timesteps)
    checkpoints/vecnormalize_<steps>.pkl
    checkpoints/latest.json       {"steps", "model", "vecnormalize"}: written last
    model.zip, vecnormalize.pkl   the final model
    tb/                           TensorBoard logs

``latest.json`` is replaced only after the files it names are complete, so a run
killed at any instant (kill -9 included) resumes from a whole checkpoint.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.atomic import atomic_path

KEEP_CHECKPOINTS = 3


@dataclass(frozen=True)
class Checkpoint:
    """A saved training state.

    Attributes:
        steps: samples trained on when it was saved.
        model_path: the SB3 model file.
        vecnormalize_path: the observation normaliser, or None when not normalising.
    """

    steps: int
    model_path: Path
    vecnormalize_path: Path | None


def load_normalizer(path: Path) -> VecNormalize:
    """A saved observation normaliser, without its venv (statistics and settings only)."""
    with path.open("rb") as f:
        return pickle.load(f)  # VecNormalize pickles without its venv


def vecnormalize_path_for(model_path: Path) -> Path:
    """The normaliser file saved with ``model_path``: ``vecnormalize.pkl`` beside a final
    ``model.zip``, ``vecnormalize_<steps>.pkl`` beside a checkpoint's ``model_<steps>.zip``
    (it may not exist: a run without normalisation)."""
    suffix = model_path.stem.removeprefix("model")
    return model_path.with_name(f"vecnormalize{suffix}.pkl")


def save_model(model: PPO, env: VecEnv, model_path: Path, vecnormalize_path: Path) -> None:
    """Save the model and, when ``env`` normalises observations, its statistics (atomically)."""
    with atomic_path(model_path) as tmp:
        model.save(tmp)
    if isinstance(env, VecNormalize):
        with atomic_path(vecnormalize_path) as tmp:
            env.save(str(tmp))


def save_checkpoint(run_dir: Path, model: PPO, env: VecEnv) -> Checkpoint:
    """Write a checkpoint of ``model`` at its current step count; keep the newest few."""
    folder = run_dir / "checkpoints"
    steps = model.num_timesteps
    model_path = folder / f"model_{steps:010d}.zip"
    stats_path = vecnormalize_path_for(model_path)
    ckpt = Checkpoint(steps, model_path, stats_path if isinstance(env, VecNormalize) else None)
    save_model(model, env, model_path, stats_path)
    pointer = {
        "steps": steps,
        "model": ckpt.model_path.name,
        "vecnormalize": ckpt.vecnormalize_path.name if ckpt.vecnormalize_path else None,
    }
    with atomic_path(folder / "latest.json") as tmp:
        tmp.write_text(json.dumps(pointer))
    for old in sorted(folder.glob("model_*.zip"))[:-KEEP_CHECKPOINTS]:
        old.unlink()
        vecnormalize_path_for(old).unlink(missing_ok=True)
    return ckpt


def latest_checkpoint(run_dir: Path) -> Checkpoint | None:
    """The newest complete checkpoint of a run, or None if it has none."""
    pointer = run_dir / "checkpoints" / "latest.json"
    if not pointer.is_file():
        return None
    data = json.loads(pointer.read_text())
    folder = pointer.parent
    vecnormalize = folder / data["vecnormalize"] if data["vecnormalize"] else None
    return Checkpoint(int(data["steps"]), folder / data["model"], vecnormalize)
