"""``RolloutRecorder``: records each step of an SRBTrack episode into a ``Rollout``.

Wrap an env, run an episode, then ``save(path)`` (or take ``rollout()``). Every
``step`` appends the SRB state, feet, phase, contacts and push after the step; ``reset``
starts a new recording. The file is the input of ``mmik``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from srb_env.rollout_file import Rollout, motion_meta, save_rollout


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

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self._steps.append(self._record(out[4]))
        return out

    def _record(self, info: dict[str, Any]) -> dict[str, np.ndarray]:
        env = self.env.unwrapped
        state, feet = env.sim.state, env.feet
        n_feet = len(feet.xy_m)
        foot_z = env.terrain.height_m(feet.xy_m)
        push_force = info.get("push_force_n")
        return {
            "time_s": np.float64(len(self._steps) + 1) / env.policy_hz,
            "reference_time_s": np.float64(info["reference_time_s"]),
            "phase_rad": np.float64(info["phase_rad"]),
            "com_pos_m": state.position_m.copy(),
            "rot": state.rotation.copy(),
            "lin_vel_mps": state.linear_velocity_mps.copy(),
            "ang_vel_radps": state.angular_velocity_radps.copy(),
            "foot_pos_m": np.column_stack([feet.xy_m, foot_z]),
            "foot_yaw_rad": feet.yaw_rad.copy(),
            "contact": feet.stance.copy(),
            "contact_points_m": np.asarray(info["contact_points_m"]).reshape(n_feet, -1, 3),
            "contact_force_n": np.asarray(info["contact_forces_n"]).reshape(n_feet, -1, 3),
            "push_force_n": np.zeros(3) if push_force is None else np.asarray(push_force, float),
            "push_point_m": np.asarray(info.get("push_point_m", state.position_m), float).copy(),
        }

    def meta(self) -> dict[str, Any]:
        """The file's description of the env, the reference motion and the policy."""
        env = self.env.unwrapped
        spec = env.spec
        return {
            "env": {
                "id": spec.id if spec else type(env).__name__,
                "kwargs": dict(spec.kwargs) if spec else {},
                "terrain": env.terrain.config(),
                "policy_hz": env.policy_hz,
                "sim_hz": env.sim_hz,
            },
            "motion": motion_meta(env.motion, env.ref),
            "policy": self.policy,
            "dt_s": 1.0 / env.policy_hz,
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
