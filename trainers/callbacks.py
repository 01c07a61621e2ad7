"""Training callbacks: a progress bar with rate and ETA, and periodic checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from trainers.checkpoints import save_checkpoint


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

    def __init__(self, run_dir: Path, every_steps: int):
        super().__init__()
        self.run_dir = run_dir
        self.every_steps = every_steps
        self.next_at = 0

    def _on_training_start(self) -> None:
        self.next_at = (self.model.num_timesteps // self.every_steps + 1) * self.every_steps

    def _on_step(self) -> bool:
        if self.model.num_timesteps >= self.next_at:
            save_checkpoint(self.run_dir, self.model, self.training_env)
            self.next_at += self.every_steps
        return True
