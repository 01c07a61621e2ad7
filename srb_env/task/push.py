"""External pushes on the SRB: a force at a body point held for a duration, and schedules.

A push is a world-frame force F (N) applied at a point fixed in the body (``point_body_m``,
body frame, m, relative to the COM; the origin means no torque) for a whole number of
simulation steps (:meth:`srb_env.sim.simulation.Simulation.push`).

A schedule (the env's ``pushes`` keyword) starts pushes at episode times ``k interval_s``
(k = 1, 2, ...) or at the listed ``times_s``, each rounded to the nearest policy step.
The direction is "random" (horizontal, uniform heading drawn from the env's seeded
generator at each push) or a given world vector. The authors' demos push with 200 N
for 0.2 s by default.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from srb_env.fields import from_fields

#: Where the pushes act, body frame, relative to the COM (m): the authors' demo pushes
#: at the body, head, arm or leg.
PUSH_POINTS_M: dict[str, tuple[float, float, float]] = {
    "body": (0.0, 0.0, 0.0),
    "head": (0.0, 0.0, 0.45),
    "arm": (0.0, -0.2, 0.25),
    "leg": (0.0, 0.1, -0.45),
}


@dataclass(frozen=True)
class PushSchedule:
    """When and how hard the env pushes (see the module docstring).

    Attributes:
        force_n: force magnitude (N), >= 0.
        duration_s: how long each push lasts (s), > 0.
        interval_s: time between push starts (s), > 0; used when ``times_s`` is None.
        times_s: explicit push start times within the episode (s), or None.
        direction: "random" or a world (3,) vector (normalised here).
        point_body_m: (3,) point of application in the body frame (m).
    """

    force_n: float = 200.0
    duration_s: float = 0.2
    interval_s: float = 2.0
    times_s: tuple[float, ...] | None = None
    direction: str | tuple[float, float, float] = "random"
    point_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.force_n) and self.force_n >= 0):
            raise ValueError(f"pushes: force_n must be finite and >= 0, got {self.force_n}")
        for name in ("duration_s", "interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"pushes: {name} must be finite and > 0, got {value}")
        if self.times_s is not None:
            times = tuple(float(t) for t in self.times_s)
            if not all(math.isfinite(t) and t >= 0 for t in times):
                raise ValueError(f"pushes: times_s must be finite and >= 0, got {self.times_s}")
            object.__setattr__(self, "times_s", tuple(sorted(times)))
        if isinstance(self.direction, str):
            if self.direction != "random":
                raise ValueError(
                    f"pushes: direction must be 'random' or a 3-vector, got {self.direction!r}"
                )
        else:
            vec = np.asarray(self.direction, dtype=float)
            if vec.shape != (3,) or not np.all(np.isfinite(vec)) or not np.linalg.norm(vec) > 0:
                raise ValueError(
                    f"pushes: direction must be 'random' or a non-zero finite 3-vector, "
                    f"got {self.direction!r}"
                )
            object.__setattr__(self, "direction", tuple(vec / np.linalg.norm(vec)))
        point = np.asarray(self.point_body_m, dtype=float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"pushes: point_body_m must be a finite 3-vector, got {point}")
        object.__setattr__(self, "point_body_m", tuple(point))

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PushSchedule:
        """Build from a dict of the attributes; unknown keys raise, listing the valid ones."""
        return from_fields(cls, config, "pushes")

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-compatible values; ``from_config(to_dict())`` is equal."""
        out = dataclasses.asdict(self)
        for name in ("times_s", "direction", "point_body_m"):
            if isinstance(out[name], tuple):
                out[name] = list(out[name])
        return out

    def starts_at_step(self, step: int, policy_hz: float) -> bool:
        """Whether a push starts with policy step ``step`` (0-based, episode time
        ``step / policy_hz``); start times are rounded to the nearest policy step."""
        if self.times_s is not None:
            return any(round(t * policy_hz) == step for t in self.times_s)
        k = round(step / (self.interval_s * policy_hz))
        return k >= 1 and round(k * self.interval_s * policy_hz) == step

    def force_vector_n(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) world force of one push; a random direction is drawn from ``rng``."""
        if self.direction == "random":
            angle = rng.uniform(0.0, 2 * math.pi)
            return self.force_n * np.array([math.cos(angle), math.sin(angle), 0.0])
        return self.force_n * np.asarray(self.direction)
