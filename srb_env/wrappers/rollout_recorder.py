"""``RolloutRecorder``: records each step of an SRBTrack episode into a ``Rollout``.

Wrap an env, run an episode, then ``save(path)`` (or take ``rollout()``). Every
``step`` appends the env's snapshot after the step (SRB state, feet, phase, contacts,
push, tracking target); ``reset`` starts a new recording. The file is the input of
``mmik``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from srb_env.rollout_file import Rollout, motion_meta, save_rollout

#: The rollout's arrays, read off the env's snapshot after each step (same names).
_RECORDED = tuple(name for name in Rollout.__dataclass_fields__ if name != "meta")


class RolloutRecorder(gym.Wrapper):
    """Record the current episode of an ``SRBTrackEnv``.

    Args:
        env: an SRBTrack env (possibly wrapped).
        policy: name or path of the policy driving it, stored in the file's meta.
    """

    def __init__(self, env: gym.Env, policy: str | None = None):
        super().__init__(env)
        self.policy = policy
        self._steps: list[dict[str, np.ndarray]] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._steps = []
        return self.env.reset(**kwargs)

    @property
    def recorded_steps(self) -> int:
        """Steps recorded since the last reset or restart."""
        return len(self._steps)

    def restart(self) -> None:
        """Forget the steps recorded so far: the recording starts again with the next step
        (a live session's "record from here"; the env is not reset)."""
        self._steps = []

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self._steps.append(self._record())
        return out

    def _record(self) -> dict[str, np.ndarray]:
        snap = self.env.unwrapped.snapshot()
        return {name: np.asarray(getattr(snap, name)) for name in _RECORDED}

    def meta(self) -> dict[str, Any]:
        """The file's description of the env, the reference motion and the policy."""
        env = self.env.unwrapped
        spec = env.spec
        return {
            "env": {"id": spec.id if spec else type(env).__name__, "config": env.config()},
            "motion": motion_meta(env.motion, env.ref),
            "policy": self.policy,
            "dt_s": env.simulation.policy_dt_s,
        }

    def rollout(self) -> Rollout:
        """The steps recorded since the last reset.

        Raises:
            RuntimeError: nothing recorded yet.
        """
        if not self._steps:
            raise RuntimeError("no steps recorded: call reset() and step() first")
        arrays = {name: np.stack([s[name] for s in self._steps]) for name in self._steps[0]}
        return Rollout(meta=self.meta(), **arrays)

    def save(self, path: str | Path) -> Path:
        """Write the recorded steps to ``path`` (atomically); returns it."""
        return save_rollout(path, self.rollout())
