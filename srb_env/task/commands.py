"""Heading commands: where the character should face, set by hand or drawn at random.

The command is the target heading yaw_hat of the observation (entries 25-26) and of the
reward's facing term. Without a command both use the reference's heading (tracking the
clip as it is). In training, :class:`HeadingSchedule` draws a new command every
``interval_s`` of episode time, uniformly within ``max_turn_deg`` of the character's
heading then, as the authors' steering controllers were trained (every 2 s, +-90 deg).
Steering needs ``reference_anchor="root"``: with the other anchors the PD law pulls the
body back to the clip's heading (docs/steering.md).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from srb_env.fields import from_fields


@dataclass(frozen=True)
class HeadingSchedule:
    """Random heading commands during an episode (training).

    Attributes:
        interval_s: time between commands (s), > 0; the first comes at ``interval_s``.
        max_turn_deg: largest change from the character's heading (deg), in [0, 180].
    """

    interval_s: float = 2.0
    max_turn_deg: float = 90.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.interval_s) and self.interval_s > 0):
            raise ValueError(f"heading_commands: interval_s must be > 0, got {self.interval_s}")
        if not (0.0 <= self.max_turn_deg <= 180.0):
            raise ValueError(
                f"heading_commands: max_turn_deg must be in [0, 180], got {self.max_turn_deg}"
            )

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> HeadingSchedule:
        """Build from a dict of the attributes; unknown keys raise, listing the valid ones."""
        return from_fields(cls, config, "heading_commands")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def due(self, step: int, policy_hz: float) -> bool:
        """Whether a new command comes with policy step ``step`` (0-based)."""
        every = max(1, round(self.interval_s * policy_hz))
        return step > 0 and step % every == 0

    def draw(self, heading_rad: float, rng: np.random.Generator) -> float:
        """A command within ``max_turn_deg`` of ``heading_rad`` (rad, world z)."""
        turn = math.radians(self.max_turn_deg)
        return float(heading_rad + rng.uniform(-turn, turn))
