"""Gymnasium registration of the SRBTrack envs (imports nothing heavy; entry points are lazy).

* ``SRBTrack-Walk-v0``, ``SRBTrack-Run-v0``, ``SRBTrack-Jump-v0``: the DeepMimic walk,
  run and jump clips on flat ground.
* ``SRBTrack-v0``: any motion, ``gym.make("SRBTrack-v0", motion=...)`` with a DeepMimic
  clip name or a DeepMimic JSON / BVH file; it has no default motion.

The episode's time limit is applied inside the env (``episode_s``, as a truncation), so
the registrations set no ``max_episode_steps``. ``gym.make`` returns the env itself, not
wrapped in Gymnasium's order-enforcing and env-checker wrappers: the env refuses a step
before reset itself (and passes the env checker, tested), and a vector env's ``set_attr``
(SB3 sets attributes on the outermost object) then reaches the env, which refuses to
change a setting outside ``reset(options=...)`` instead of the wrapper silently keeping
the value. See docs/environment.md.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

#: Registered ids with a fixed motion, and their keywords. kp in the authors' range (120 for
#: the walk to 340): 340 for the run; 120 for the jump, which moves at walking speed and
#: survived longer at 120 than at 340 under zero action (docs/environment.md).
REGISTERED: dict[str, dict[str, Any]] = {
    "SRBTrack-Walk-v0": {"motion": "walk", "kp": 120.0},
    "SRBTrack-Run-v0": {"motion": "run", "kp": 340.0},
    "SRBTrack-Jump-v0": {"motion": "jump", "kp": 120.0},
}
#: The id taking any motion.
ANY_MOTION_ID = "SRBTrack-v0"
#: Registration options that make ``gym.make`` return the env unwrapped (module docstring).
_UNWRAPPED = {"order_enforce": False, "disable_env_checker": True}


def make_srb_track(**kwargs: Any) -> gym.Env:
    """Entry point of ``SRBTrack-v0``: an ``SRBTrackEnv`` whose ``motion`` must be given."""
    if "motion" not in kwargs:
        raise TypeError(
            f'{ANY_MOTION_ID} needs a motion keyword: gym.make("{ANY_MOTION_ID}", '
            'motion="walk" | "run" | "jump" | a DeepMimic .txt/.json or .bvh path)'
        )
    from srb_env.envs.srb_track import SRBTrackEnv

    return SRBTrackEnv(**kwargs)


def register_envs() -> None:
    """Register every SRBTrack id (idempotent)."""
    for env_id, kwargs in REGISTERED.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point="srb_env.envs.srb_track:SRBTrackEnv",
                kwargs=kwargs,
                **_UNWRAPPED,
            )
    if ANY_MOTION_ID not in gym.registry:
        gym.register(
            ANY_MOTION_ID, entry_point="srb_env.envs.registration:make_srb_track", **_UNWRAPPED
        )
