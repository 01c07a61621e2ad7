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

#: The rollout's arrays on the controllers in force, from ``controllers.state()``.
_CONTROLLER_FIELDS = ("controller", "blend_weight", "clip_time_s")
#: The rollout's arrays, read off the env's snapshot after each step (same names).
_RECORDED = tuple(
    name for name in Rollout.__dataclass_fields__ if name not in ("meta", *_CONTROLLER_FIELDS)
)


class RolloutRecorder(gym.Wrapper):
    """Record the current episode of an ``SRBTrackEnv``.

    Args:
        env: an SRBTrack env (possibly wrapped).
        policy: name or path of the policy driving it, stored in the file's meta.
        controllers: for a run of several controllers, what drives the env
            (``trainers.blended_policy.BlendedController``: its ``state()`` after each
            step and its ``controllers_meta()``); None: ``policy`` alone.
    """

    def __init__(self, env: gym.Env, policy: str | None = None, controllers: Any = None):
        super().__init__(env)
        self.policy = policy
        self.controllers = controllers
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
        out = {name: np.asarray(getattr(snap, name)) for name in _RECORDED}
        if self.controllers is None:
            pair, weight, times = (0, 0), 0.0, (snap.reference_time_s, snap.reference_time_s)
        else:
            pair, weight, times = self.controllers.state()
        out.update(
            controller=np.asarray(pair, dtype=np.int64),
            blend_weight=np.asarray(weight, dtype=float),
            clip_time_s=np.asarray(times, dtype=float),
        )
        return out

    def meta(self) -> dict[str, Any]:
        """The file's description of the env, the reference motion and the policy."""
        env = self.env.unwrapped
        spec = env.spec
        if self.controllers is None:
            controllers = [{"policy": self.policy, "motion": motion_meta(env.motion, env.ref)}]
        else:
            controllers = self.controllers.controllers_meta()
        return {
            "env": {"id": spec.id if spec else type(env).__name__, "config": env.config()},
            "motion": motion_meta(env.motion, env.ref),
            "policy": self.policy,
            "dt_s": env.simulation.policy_dt_s,
            "controllers": controllers,
            "randomization": env.randomization,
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
