"""Checkpoints of a training run: model, observation normaliser and step count, written atomically.

Layout of a run directory::

    config.json                   the run's full configuration
    checkpoints/model_<steps>.zip the PPO model (SB3 format, holds num_timesteps)
    checkpoints/vecnormalize_<steps>.pkl
    checkpoints/policy_<steps>.json, .npz   the policy file (``trainers.policy_file``)
    checkpoints/latest.json       {"steps", "model", "vecnormalize"}: written last
    policy.json, policy.npz       the final policy: what srb-eval and --init-from read
    model.zip, vecnormalize.pkl   the final model as an SB3 export (its statistics hold
                                  the never-varied rule, as the policy file's do)
    eval.csv                      periodic evaluations
    tb/                           TensorBoard logs
    .lock                         held by the srb-train working on it (``trainers.run_lock``)

``latest.json`` is replaced only after the files it names are complete, so a run
killed at any instant (kill -9 included) resumes from a whole checkpoint. The SB3
pickles of ``checkpoints/`` are the training state that ``--resume`` reads: resume only
runs you made.
"""

from __future__ import annotations

import json
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from srb_env.atomic import atomic_path
from trainers.policy_file import PolicyFile, write_policy_file

KEEP_CHECKPOINTS = 3
CHECKPOINT_DIR = "checkpoints"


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
    """A saved SB3 observation normaliser, without its venv. It is a pickle: only for
    files of your own runs or trusted ones (``--trust-pickle``)."""
    with path.open("rb") as f:
        # VecNormalize pickles without its venv.
        return pickle.load(f)  # noqa: S301  (own runs' files, or trusted: --trust-pickle)


def _steps_suffix(model_path: Path) -> str:
    return model_path.stem.removeprefix("model")


def vecnormalize_path_for(model_path: Path) -> Path:
    """The normaliser file saved with ``model_path``: ``vecnormalize.pkl`` beside a final
    ``model.zip``, ``vecnormalize_<steps>.pkl`` beside a checkpoint's ``model_<steps>.zip``
    (it may not exist: a run without normalisation)."""
    return model_path.with_name(f"vecnormalize{_steps_suffix(model_path)}.pkl")


def policy_path_for(model_path: Path) -> Path:
    """The policy file saved with ``model_path``: ``policy.json`` beside ``model.zip``,
    ``policy_<steps>.json`` beside ``model_<steps>.zip``."""
    return model_path.with_name(f"policy{_steps_suffix(model_path)}.json")


def run_config_path_for(model_path: Path) -> Path:
    """The ``config.json`` of the run a model file belongs to (a checkpoint's is in the
    run directory above ``checkpoints/``)."""
    folder = model_path.parent
    if folder.name == CHECKPOINT_DIR:
        folder = folder.parent
    return folder / "config.json"


def save_model(
    model: PPO,
    env: VecEnv,
    model_path: Path,
    trained_on: tuple[str, dict[str, Any]],
    export: bool = False,
) -> None:
    """Save the policy file, the SB3 model and, when ``env`` normalises observations, its
    statistics beside ``model_path`` (each atomically).

    Args:
        model: the model.
        env: the training env (a ``VecNormalize`` when normalising).
        model_path: the SB3 model file; the others are named after it.
        trained_on: (env id, env keywords) of the run.
        export: the SB3 normaliser written with the never-varied rule, as the policy file
            holds it (the final model, for plain SB3 users); else the running statistics
            (a checkpoint, for ``--resume``).
    """
    normalizer = env if isinstance(env, VecNormalize) else None
    contents = PolicyFile.of_model(model, normalizer, *trained_on)
    write_policy_file(policy_path_for(model_path), contents)
    with atomic_path(model_path) as tmp:
        model.save(tmp)
    stats_path = vecnormalize_path_for(model_path)
    if normalizer is not None and export:
        contents.normalizer.save_into_vec_normalize(normalizer, stats_path)
    elif normalizer is not None:
        with atomic_path(stats_path) as tmp:
            normalizer.save(str(tmp))


def save_checkpoint(
    run_dir: Path, model: PPO, env: VecEnv, trained_on: tuple[str, dict[str, Any]]
) -> Checkpoint:
    """Write a checkpoint of ``model`` at its current step count; keep the newest few."""
    folder = run_dir / CHECKPOINT_DIR
    steps = model.num_timesteps
    model_path = folder / f"model_{steps:010d}.zip"
    stats_path = vecnormalize_path_for(model_path)
    ckpt = Checkpoint(steps, model_path, stats_path if isinstance(env, VecNormalize) else None)
    save_model(model, env, model_path, trained_on)
    pointer = {
        "steps": steps,
        "model": ckpt.model_path.name,
        "vecnormalize": ckpt.vecnormalize_path.name if ckpt.vecnormalize_path else None,
    }
    with atomic_path(folder / "latest.json") as tmp:
        tmp.write_text(json.dumps(pointer))
    for old in sorted(folder.glob("model_*.zip"))[:-KEEP_CHECKPOINTS]:
        remove_checkpoint(old)
    return ckpt


def remove_checkpoint(model_path: Path) -> None:
    """Delete a checkpoint's files."""
    policy = policy_path_for(model_path)
    for path in (model_path, vecnormalize_path_for(model_path), policy, policy.with_suffix(".npz")):
        path.unlink(missing_ok=True)


def latest_checkpoint(run_dir: Path) -> Checkpoint | None:
    """The newest complete checkpoint of a run (as ``latest.json`` names it), or None if
    it has none."""
    pointer = run_dir / CHECKPOINT_DIR / "latest.json"
    if not pointer.is_file():
        return None
    data = json.loads(pointer.read_text())
    folder = pointer.parent
    vecnormalize = folder / data["vecnormalize"] if data["vecnormalize"] else None
    return Checkpoint(int(data["steps"]), folder / data["model"], vecnormalize)


def checkpoints_newest_first(run_dir: Path, normalizes: bool) -> list[Checkpoint]:
    """The run's checkpoints whose files are all there, newest first (whatever
    ``latest.json`` says: the fall-back when the newest cannot be loaded)."""
    found = []
    for model_path in sorted((run_dir / CHECKPOINT_DIR).glob("model_*.zip"), reverse=True):
        try:
            steps = int(_steps_suffix(model_path).removeprefix("_"))
        except ValueError:
            continue  # not a checkpoint's name (model_x.zip.corrupt, ...)
        stats = vecnormalize_path_for(model_path)
        if normalizes and not stats.is_file():
            continue
        found.append(Checkpoint(steps, model_path, stats if normalizes else None))
    return found
