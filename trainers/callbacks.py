"""Training callbacks: a progress bar with rate and ETA, periodic checkpoints and
evaluations, and a curriculum over the env's episode randomisation."""

from __future__ import annotations

import csv
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from srb_env.atomic import atomic_path
from trainers.checkpoints import save_checkpoint
from trainers.config import CurriculumConfig
from trainers.eval_csv import read_eval_rows


def evaluation_summary(
    policy: Any, env_id: str, env_kwargs: dict[str, Any], episodes: int
) -> dict[str, Any]:
    """``EvalSummary`` fields of ``episodes`` seeded episodes (seeds 10_000 + i, disjoint
    from the training seeds) of the deterministic ``policy`` (a ``trainers.policy.Policy``)."""
    from trainers.evaluate import EvalSummary, evaluate

    stats = evaluate(policy, env_id, env_kwargs, episodes, seed=10_000)
    return EvalSummary.of(stats).__dict__


def write_eval_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``eval.csv`` (atomically) with ``rows``, the columns of the last row."""
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[-1]), restval="")
        writer.writeheader()
        writer.writerows(rows)


class ProgressBar(BaseCallback):
    """tqdm bar over the run's total samples (resumed runs start where they stopped).

    The postfix shows the mean episode length and return of the last 100 episodes.
    """

    def __init__(self, total_steps: int):
        super().__init__()
        self.total_steps = total_steps
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(
            total=self.total_steps,
            initial=self.model.num_timesteps,
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
            smoothing=0.05,
        )

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_rollout_end(self) -> None:
        episodes = self.model.ep_info_buffer
        if episodes:
            self.bar.set_postfix(
                ep_len=f"{np.mean([e['l'] for e in episodes]):.0f}",
                ep_ret=f"{np.mean([e['r'] for e in episodes]):.1f}",
            )

    def _on_training_end(self) -> None:
        self.bar.close()


class PeriodicCheckpoint(BaseCallback):
    """Save a checkpoint every ``every_steps`` samples (see ``trainers.checkpoints``)."""

    def __init__(self, run_dir: Path, every_steps: int, trained_on: tuple[str, dict[str, Any]]):
        super().__init__()
        self.run_dir, self.trained_on = run_dir, trained_on
        self.every_steps = every_steps
        self.next_at = 0

    def _on_training_start(self) -> None:
        self.next_at = (self.model.num_timesteps // self.every_steps + 1) * self.every_steps

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next_at:
            save_checkpoint(self.run_dir, self.model, self.training_env, self.trained_on)
            self.next_at += self.every_steps
        return True


class CurriculumLevel:
    """The curriculum's state: the level and the window of the latest episodes' outcomes
    (a thin class over :class:`trainers.config.CurriculumConfig`'s rule).

    Args:
        config: the rule (window, survival rate, step).
        level: the level to start at, in [0, 1].
    """

    def __init__(self, config: CurriculumConfig, level: float):
        self.config = config
        self.level = float(level)
        self.window: deque[bool] = deque(maxlen=config.window_episodes)

    @property
    def survival(self) -> float | None:
        """The rolling survival of the window (None while it is empty)."""
        return sum(self.window) / len(self.window) if self.window else None

    def record(self, survived: bool) -> bool:
        """Count one finished episode; returns whether the level rose (the window is full
        and survived at least ``config.survival``; below level 1). The window starts
        afresh after a rise, so each level is judged on its own episodes."""
        self.window.append(bool(survived))
        full = len(self.window) == self.window.maxlen
        if not (full and self.level < 1.0 and self.survival >= self.config.survival):
            return False
        self.level = min(1.0, round(self.level + self.config.level_step, 9))
        self.window.clear()
        return True


class Curriculum(BaseCallback):
    """Raise the training envs' randomisation level (``SRBTrackEnv.set_randomize_level``,
    from their next reset on) by :class:`CurriculumLevel`'s rule, over the episodes the
    envs finish (survived: ended by the time limit). Logs ``curriculum/level`` and
    ``curriculum/survival`` to TensorBoard; :class:`PeriodicEvaluation` writes the level
    to ``eval.csv`` (``curriculum_level``), from which a resumed run starts again.
    """

    def __init__(self, run_dir: Path, config: CurriculumConfig, level: float):
        super().__init__()
        self.path = run_dir / "eval.csv"
        self.state = CurriculumLevel(config, level)

    @property
    def level(self) -> float:
        return self.state.level

    def _on_training_start(self) -> None:
        steps = self.model.num_timesteps
        if self.path.is_file():
            rows = [r for r in read_eval_rows(self.path) if int(r["samples"]) <= steps]
            if rows and rows[-1].get("curriculum_level"):
                self.state.level = float(rows[-1]["curriculum_level"])
        self.training_env.env_method("set_randomize_level", self.state.level)

    def _on_step(self) -> bool:
        rose = False
        for info in self.locals["infos"]:
            if "episode" in info:  # Monitor's record: this env's episode ended
                rose |= self.state.record(bool(info.get("TimeLimit.truncated")))
        if rose:
            self.training_env.env_method("set_randomize_level", self.state.level)
        self.logger.record("curriculum/level", self.state.level)
        if self.state.survival is not None:
            self.logger.record("curriculum/survival", self.state.survival)
        return True


class PeriodicEvaluation(BaseCallback):
    """Every ``every_steps`` samples, run seeded evaluation episodes and log them.

    Appends a row to ``<run_dir>/eval.csv`` (samples, training wall time so far, not
    counting the evaluations themselves, survival, COM and foot errors, mean reward, the
    contact QP's fallbacks in the evaluation episodes and in training so far) and the
    same to TensorBoard under ``eval/`` (training's fallbacks as ``train/qp_fallbacks``,
    every step). The episodes use the deterministic policy with the current observation
    normalisation, seeds 10_000 + i (disjoint from the training seeds). A run resumed from
    a checkpoint on the evaluation grid whose row is missing (killed while evaluating)
    evaluates it first. With a ``curriculum``, each row also holds its level
    (``curriculum_level``); the evaluation episodes use the run's env keywords as
    configured (the randomisation at its configured level), so rows stay comparable.
    """

    def __init__(
        self,
        run_dir: Path,
        env_id: str,
        env_kwargs: dict,
        every_steps: int,
        episodes: int,
        episode_s: float,
        curriculum: Curriculum | None = None,
    ):
        super().__init__()
        self.curriculum = curriculum
        self.path = run_dir / "eval.csv"
        self.every_steps, self.episodes = every_steps, episodes
        self.env_id, self.env_kwargs = env_id, {**env_kwargs, "episode_s": episode_s}
        self.next_at = 0
        self.rows: list[dict] = []
        self._clock_origin = 0.0
        self.train_qp_fallbacks = 0

    def _on_training_start(self) -> None:
        steps = self.model.num_timesteps
        self.next_at = (steps // self.every_steps + 1) * self.every_steps
        # A resumed run keeps its earlier rows (up to the checkpoint it resumed from) and
        # its wall clock and fallback count go on from the last of them.
        if self.path.is_file():
            self.rows = [r for r in read_eval_rows(self.path) if int(r["samples"]) <= steps]
        last = self.rows[-1] if self.rows else {}
        self._clock_origin = time.monotonic() - float(last.get("wall_s", 0.0))
        self.train_qp_fallbacks = int(last.get("train_qp_fallbacks") or 0)
        on_grid = steps > 0 and steps % self.every_steps == 0
        if on_grid and int(last.get("samples", -1)) != steps:
            self.evaluate_now()

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        self.train_qp_fallbacks += sum(bool(info.get("qp_fallback")) for info in infos)
        self.logger.record("train/qp_fallbacks", self.train_qp_fallbacks)
        if self.model.num_timesteps >= self.next_at:
            self.next_at += self.every_steps
            self.evaluate_now()
        return True

    def evaluate_now(self) -> None:
        from trainers.policy import Policy

        started = time.monotonic()
        policy = Policy.from_model(self.model, self.training_env)
        row = {
            "samples": self.model.num_timesteps,
            "wall_s": time.monotonic() - self._clock_origin,
            **evaluation_summary(policy, self.env_id, self.env_kwargs, self.episodes),
            "train_qp_fallbacks": self.train_qp_fallbacks,
        }
        if self.curriculum is not None:
            row["curriculum_level"] = self.curriculum.level
        self.rows.append(row)
        self._clock_origin += time.monotonic() - started  # evaluation is not training time
        write_eval_csv(self.path, self.rows)
        for key in (
            "survival",
            "com_error_cm",
            "velocity_error_mps",
            "foot_error_cm",
            "mean_reward",
            "qp_fallbacks",
        ):
            if row[key] is not None:
                self.logger.record(f"eval/{key}", row[key])
