"""The tracking task on top of the simulation: what the policy sees, does and is paid.

One concept per module, pure functions for the maths:

* :mod:`~srb_env.task.tracking`: :class:`TrackingTask`, the hooks the env calls around
  each simulation step (``before_step``: action -> control, pushes; ``after_step``:
  observation, reward, termination).
* :mod:`~srb_env.task.config`: :class:`TaskConfig`, the task's frozen configuration.
* :mod:`~srb_env.task.action`: validation and scaling of the 10-D action.
* :mod:`~srb_env.task.phase`: the phase rate (supplement section 2: eq. 5 and the
  contact-timing rule).
* :mod:`~srb_env.task.observation`: the observation vector in the heading frame.
* :mod:`~srb_env.task.reward`: the tracking reward.
* :mod:`~srb_env.task.outputs`: observation and reward in one compiled call.
* :mod:`~srb_env.task.termination`: the supplement's termination rules.
* :mod:`~srb_env.task.push`: push schedules (when the world pushes the body).
* :mod:`~srb_env.task.randomize`: episode randomisation (terrain, pushes and reset noise
  drawn at each reset, scaled by a curriculum level).

See docs/architecture.md and docs/environment.md.
"""

from srb_env.task.config import TaskConfig
from srb_env.task.tracking import TaskOutputs, TrackingTask

__all__ = ["TaskConfig", "TaskOutputs", "TrackingTask"]
