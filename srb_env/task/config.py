"""The task's configuration: a frozen record of what the tracking task rewards, when an
episode ends and how the world disturbs it, with its own JSON form."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from srb_env.fields import from_fields
from srb_env.task.action import ACTION_SCALE
from srb_env.task.commands import HeadingSchedule
from srb_env.task.phase import PhaseParams
from srb_env.task.push import PushSchedule
from srb_env.task.randomize import EpisodeRandomization
from srb_env.task.reward import RewardWeights

#: Supplement: "episodes were set to terminate when they exceeded 3 seconds".
DEFAULT_EPISODE_S = 3.0
#: Largest ``action_scale`` accepted (landing offsets of 2 m are past any stride).
MAX_ACTION_SCALE = 2.0


def _record(value: Any, record: type, name: str) -> Any:
    """A NamedTuple record from itself, a dict of its fields or None (its defaults)."""
    if value is None:
        return record()
    if isinstance(value, record):
        return value
    if isinstance(value, dict):
        return from_fields(record, value, name)
    raise TypeError(f"{name} must be None, a dict or a {record.__name__}, got {value!r}")


def phase_params(value: Any) -> PhaseParams:
    """The checked phase adjustment of ``value``: a ``PhaseParams``, a dict of its fields
    or None (the defaults: eq. 5 and the contact-timing rules).

    Raises:
        TypeError, ValueError: a value of another type or a bad field (named).
    """
    return _record(value, PhaseParams, "phase_params").checked()


@dataclass(frozen=True)
class TaskConfig:
    """What the tracking task is (see docs/environment.md).

    Attributes:
        episode_s: episode length (s), > 0; reaching it truncates the episode.
        phase_params: the phase adjustment (eq. 5, contact timing); a dict of its fields
            is accepted.
        reward_weights: the reward's weights; a dict of its fields is accepted.
        pushes: a push schedule, a dict of its fields (e.g. ``{"force_n": 200,
            "duration_s": 0.2, "interval_s": 2, "direction": "random"}``), or None for no
            scheduled pushes.
        heading_commands: random heading commands (a ``HeadingSchedule`` or a dict of
            its fields, e.g. ``{"interval_s": 2, "max_turn_deg": 90}``), or None for none
            (commands can still be set by hand).
        randomize: episode randomisation (an ``EpisodeRandomization`` or a dict of its
            fields, e.g. ``{"level": 0.5, "pushes": null}``): at each reset a terrain,
            a push schedule and reset noise drawn from the env's seeded generator
            (``srb_env.task.randomize``); None: none.
        action_scale: the action's multiplier after clipping to [-1, 1]
            (``srb_env.task.action``): the largest landing offset (m) and velocity offsets
            (m/s, rad/s) the policy can ask for; > 0 and at most 2. The authors' 0.2 by
            default.

    Raises:
        ValueError, TypeError: a bad value or key (named).
    """

    episode_s: float = DEFAULT_EPISODE_S
    phase_params: PhaseParams = field(default_factory=PhaseParams)
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    pushes: PushSchedule | None = None
    heading_commands: HeadingSchedule | None = None
    randomize: EpisodeRandomization | None = None
    action_scale: float = ACTION_SCALE

    def __post_init__(self) -> None:
        if isinstance(self.episode_s, bool) or not isinstance(self.episode_s, int | float):
            raise TypeError(f"episode_s must be a number, got {self.episode_s!r}")
        if not (math.isfinite(self.episode_s) and self.episode_s > 0):
            raise ValueError(f"episode_s must be finite and > 0, got {self.episode_s}")
        object.__setattr__(self, "episode_s", float(self.episode_s))
        scale = self.action_scale
        if isinstance(scale, bool) or not isinstance(scale, int | float):
            raise TypeError(f"action_scale must be a number, got {scale!r}")
        if not (math.isfinite(scale) and 0 < scale <= MAX_ACTION_SCALE):
            raise ValueError(f"action_scale must be in (0, {MAX_ACTION_SCALE:g}], got {scale}")
        object.__setattr__(self, "action_scale", float(scale))
        weights = _record(self.reward_weights, RewardWeights, "reward_weights").checked()
        object.__setattr__(self, "phase_params", phase_params(self.phase_params))
        object.__setattr__(self, "reward_weights", weights)
        for name, schedule in (
            ("pushes", PushSchedule),
            ("heading_commands", HeadingSchedule),
            ("randomize", EpisodeRandomization),
        ):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, schedule.from_config(value))
            elif value is not None and not isinstance(value, schedule):
                raise TypeError(
                    f"{name} must be None, a dict or a {schedule.__name__}, "
                    f"got {type(value).__name__}"
                )

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-compatible values; ``TaskConfig(**to_dict())`` is equal."""
        return {
            "episode_s": self.episode_s,
            "phase_params": self.phase_params._asdict(),
            "reward_weights": self.reward_weights._asdict(),
            "pushes": None if self.pushes is None else self.pushes.to_dict(),
            "heading_commands": (
                None if self.heading_commands is None else self.heading_commands.to_dict()
            ),
            "randomize": None if self.randomize is None else self.randomize.to_dict(),
            "action_scale": self.action_scale,
        }

    def replace(self, **changes: Any) -> TaskConfig:
        """A copy with ``changes`` applied and validated.

        Raises:
            ValueError: an unknown field or a bad value.
        """
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown task setting(s) {unknown}")
        return dataclasses.replace(self, **changes)
