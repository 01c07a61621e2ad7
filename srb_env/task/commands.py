"""Heading commands: where the character should face, set by hand or drawn at random.

The command is the target heading yaw_hat of the observation (entries 25-26) and of the
reward's facing term. Without a command both use the reference's heading (tracking the
clip as it is). In training, :class:`HeadingSchedule` draws a new command every
``interval_s`` of episode time, uniformly within ``max_turn_deg`` of the character's
heading then, as the authors' steering controllers were trained (every 2 s, +-90 deg).
With ``interval_max_s`` the time to the next command is drawn uniformly in
[``interval_s``, ``interval_max_s``], and with ``relative_to="command"`` the new command
lies within ``max_turn_deg`` of the previous one: issue 12's measurement (a step change
of the command of up to 90 deg every 2-4 s).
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
        interval_max_s: with a value (s, >= ``interval_s``), the time to each command
            (the first too) is drawn uniformly in [``interval_s``, ``interval_max_s``],
            rounded to policy steps; None: every ``interval_s``.
        relative_to: "heading": a command within ``max_turn_deg`` of the character's
            heading then; "command": of the previous command (a step change of at most
            ``max_turn_deg``).
    """

    interval_s: float = 2.0
    max_turn_deg: float = 90.0
    interval_max_s: float | None = None
    relative_to: str = "heading"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.interval_s) and self.interval_s > 0):
            raise ValueError(f"heading_commands: interval_s must be > 0, got {self.interval_s}")
        if not (0.0 <= self.max_turn_deg <= 180.0):
            raise ValueError(
                f"heading_commands: max_turn_deg must be in [0, 180], got {self.max_turn_deg}"
            )
        top = self.interval_max_s
        if top is not None and not (math.isfinite(top) and top >= self.interval_s):
            raise ValueError(
                f"heading_commands: interval_max_s must be >= interval_s = {self.interval_s}"
                f" or null, got {top}"
            )
        if self.relative_to not in ("heading", "command"):
            raise ValueError(
                "heading_commands: relative_to must be 'heading' or 'command',"
                f" got {self.relative_to!r}"
            )

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> HeadingSchedule:
        """Build from a dict of the attributes; unknown keys raise, listing the valid ones."""
        return from_fields(cls, config, "heading_commands")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def next_step(self, step: int, policy_hz: float, rng: np.random.Generator) -> int:
        """The policy step (0-based) of the command after one at ``step`` (0: the start);
        ``rng`` is drawn from only with ``interval_max_s``."""
        interval_s = self.interval_s
        if self.interval_max_s is not None:
            interval_s = float(rng.uniform(self.interval_s, self.interval_max_s))
        return step + max(1, round(interval_s * policy_hz))

    def draw(
        self, heading_rad: float, command_rad: float | None, rng: np.random.Generator
    ) -> float:
        """A command within ``max_turn_deg`` of ``heading_rad`` (the character's, rad about
        world z), or of ``command_rad`` (the previous command) with ``relative_to=
        "command"`` when there is one."""
        turn = math.radians(self.max_turn_deg)
        base = heading_rad
        if self.relative_to == "command" and command_rad is not None:
            base = command_rad
        return float(base + rng.uniform(-turn, turn))
