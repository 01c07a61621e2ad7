"""One clip's settings: how its file is read, cut, looped and its contacts found.

:class:`ClipSettings` is the one record that ``srb-ref``, every env
(``gym.make("SRBTrack-v0", motion=..., clip={...})``), ``srb-train`` (through its
``env_kwargs``), the rollout file (the env's config) and ``mmik`` read, so what the
plot shows is what training gets. A clip file may carry its settings in a sidecar
JSON beside it (``clip.bvh`` -> ``clip.clip.json``); explicit settings override the
sidecar's, key by key. See docs/reference-motion.md.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from srb_env.fields import from_fields
from srb_env.reference.contacts import ContactParams

#: Values of ``loop``: keep the file's choice, force a loop or an open clip, or cut one
#: cycle out of an open clip's moving part and loop it.
LOOP_CHOICES = ("auto", "loop", "open", "cycle")
#: Values of ``turn``: keep a turn of at least ``min_turn_deg`` a cycle, keep any turn,
#: or straighten the clip.
TURN_CHOICES = ("auto", "keep", "straighten")
#: Sidecar suffix: ``walk.bvh`` -> ``walk.clip.json``.
SIDECAR_SUFFIX = ".clip.json"


@dataclass(frozen=True)
class ClipSettings:
    """Per-clip settings (JSON values; every field has a default).

    Attributes:
        height_threshold_m: contact height threshold above the local ground (m);
            None adapts it from 0.05 m to the clip (docs/reference-motion.md).
        speed_threshold_mps: contact speed threshold (m/s); None adapts it from 0.5 m/s.
        min_duration_s: contact and swing runs shorter than this are merged (s).
        scale: metres per BVH file unit; None guesses it from the rest pose.
        trim_start: frames dropped at the start; None drops a leading rest-pose frame
            (an implausible COM speed at frame 0), with a message.
        trim_end: frames dropped at the end.
        loop: one of ``LOOP_CHOICES``; "auto" loops a clip its file marks as a loop,
            cuts a cycle out of an open clip that starts and ends at rest and walks
            in between, and keeps other open clips open (with a message).
        turn: one of ``TURN_CHOICES``.
        min_turn_deg: with ``turn="auto"``, a loop turning less than this a cycle is
            played straight (its turn is removed as drift, and reported).
    """

    height_threshold_m: float | None = None
    speed_threshold_mps: float | None = None
    min_duration_s: float = 0.07
    scale: float | None = None
    trim_start: int | None = None
    trim_end: int = 0
    loop: str = "auto"
    turn: str = "auto"
    min_turn_deg: float = 10.0

    def __post_init__(self) -> None:
        for name in ("height_threshold_m", "speed_threshold_mps", "scale"):
            value = getattr(self, name)
            if value is not None and not _positive(value):
                raise ValueError(f"clip setting {name} = {value!r} must be a number > 0 or null")
        for name in ("min_duration_s", "min_turn_deg"):
            value = getattr(self, name)
            if not (_positive(value) or value == 0):
                raise ValueError(f"clip setting {name} = {value!r} must be a number >= 0")
        for name in ("trim_start", "trim_end"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise ValueError(f"clip setting {name} = {value!r} must be a whole frame count")
            if value is not None and value < 0:
                raise ValueError(f"clip setting {name} = {value!r} must be >= 0")
        if self.loop not in LOOP_CHOICES:
            raise ValueError(f"clip setting loop = {self.loop!r}: choose one of {LOOP_CHOICES}")
        if self.turn not in TURN_CHOICES:
            raise ValueError(f"clip setting turn = {self.turn!r}: choose one of {TURN_CHOICES}")

    @classmethod
    def from_dict(
        cls, values: dict[str, Any] | ClipSettings | None, what: str = "clip"
    ) -> ClipSettings:
        """Settings from a dict of fields (unknown keys named), or as they are."""
        if values is None:
            return cls()
        if isinstance(values, ClipSettings):
            return values
        if not isinstance(values, dict):
            raise TypeError(f"{what} must be a dict of clip settings, got {type(values).__name__}")
        return from_fields(cls, values, what)

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON values; ``ClipSettings(**to_dict())`` is equal."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> ClipSettings:
        """A copy with ``changes`` applied and validated."""
        return from_fields(ClipSettings, {**self.to_dict(), **changes}, "clip")

    def contact_params(
        self, height_threshold_m: float, speed_threshold_mps: float
    ) -> ContactParams:
        """The detector's thresholds, with the given values where this leaves them adaptive."""
        return ContactParams(
            height_threshold_m=self.height_threshold_m or height_threshold_m,
            speed_threshold_mps=self.speed_threshold_mps or speed_threshold_mps,
            min_duration_s=self.min_duration_s,
        )


def _positive(value: Any) -> bool:
    return (
        not isinstance(value, bool)
        and isinstance(value, int | float)
        and math.isfinite(value)
        and value > 0
    )


def sidecar_path(clip_path: str | Path) -> Path:
    """Where a clip file's settings sidecar lives: ``name.bvh`` -> ``name.clip.json``."""
    path = Path(clip_path)
    return path.with_name(path.stem + SIDECAR_SUFFIX)


def resolve_settings(
    spec: str | Path, explicit: dict[str, Any] | ClipSettings | None
) -> tuple[ClipSettings, str | None]:
    """The settings of clip ``spec``: its sidecar's (if any) overridden by ``explicit``.

    Returns:
        The settings and the sidecar read (None when there is none).

    Raises:
        ValueError: the sidecar is not a JSON object of known settings (named).
    """
    base: dict[str, Any] = {}
    sidecar = sidecar_path(spec)
    read = None
    if Path(spec).suffix and sidecar.is_file():
        try:
            base = json.loads(sidecar.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{sidecar}: not valid JSON ({err})") from err
        if not isinstance(base, dict):
            raise ValueError(f"{sidecar}: expected a JSON object of clip settings")
        from_fields(ClipSettings, base, str(sidecar))
        read = str(sidecar)
    if isinstance(explicit, ClipSettings):
        explicit = explicit.to_dict()
    return from_fields(ClipSettings, {**base, **(explicit or {})}, "clip"), read
