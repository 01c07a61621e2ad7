"""Episode randomisation: a new terrain, push schedule and reset noise drawn at each reset.

The env's ``randomize`` keyword (:class:`EpisodeRandomization` or a dict of its fields)
says what to draw; at every reset the env draws an :class:`EpisodeSample` from its
seeded ``np_random`` (:func:`sample_episode`) and applies it as reset options
(``terrain``, ``pushes``) plus a :class:`~srb_env.sim.simulation.StatePerturbation` of the
start state, so the same seed gives the same sequence of episodes.

Every range is a pair ``(easiest, hardest)``. The curriculum ``level`` L in [0, 1]
narrows each to its easy end: a value is drawn uniformly between ``easiest`` and
``easiest + L (hardest - easiest)`` (L = 0: always the easiest value; L = 1: the whole
range). The terrain kind's weights, the height fields' feature sizes and seeds and the
push points are drawn as given at every level.

The terrains are :mod:`srb_env.terrain`'s, along +x (the direction the built-in clips
travel), level where the episode starts: a height field's level disc is centred on the
start, stairs begin ``stairs_ahead_m`` ahead of it and a slope passes through the
origin. The pushes are :class:`~srb_env.task.push.PushSchedule` s with a random
horizontal direction per push.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from srb_env.fields import from_fields
from srb_env.sim.simulation import StatePerturbation
from srb_env.task.push import PUSH_POINTS_M, PushSchedule
from srb_env.terrain import make_terrain

#: Terrain kinds the randomisation draws from.
TERRAIN_KINDS = ("flat", "heightfield", "slope", "stairs")

#: Reset noise at scale 1: the largest change per axis (world x, y, z) of the start
#: state's orientation (rotation vector, rad), COM velocity (m/s) and angular velocity
#: (rad/s); each entry is drawn uniformly within +-scale times these.
NOISE_ROTATION_RAD = (0.1, 0.1, 0.1)
NOISE_LINEAR_VELOCITY_MPS = (0.5, 0.5, 0.2)
NOISE_ANGULAR_VELOCITY_RADPS = (1.0, 1.0, 1.0)
#: The largest ``reset_shift_m`` (m).
MAX_RESET_SHIFT_M = 0.5

Range = tuple[float, float]


def scaled_range(easiest_hardest: Range, level: float) -> Range:
    """The part of ``(easiest, hardest)`` in play at curriculum ``level`` in [0, 1]:
    ``(easiest, easiest + level (hardest - easiest))``."""
    easiest, hardest = easiest_hardest
    return easiest, easiest + level * (hardest - easiest)


def draw(rng: np.random.Generator, easiest_hardest: Range, level: float) -> float:
    """A value uniform on :func:`scaled_range` (one draw from ``rng`` whatever the range)."""
    low, high = scaled_range(easiest_hardest, level)
    return float(low + (high - low) * rng.random())


def _pair(owner: str, name: str, value: Any, low: float, high: float) -> Range:
    """``value`` as an (easiest, hardest) pair of finite numbers in [low, high]."""
    try:
        pair = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        pair = ()
    if len(pair) != 2 or not all(math.isfinite(v) and low <= v <= high for v in pair):
        raise ValueError(
            f"{owner}.{name} must be [easiest, hardest], two numbers in [{low:g}, {high:g}], "
            f"got {value!r}"
        )
    return pair


def _check_terrain(owner: str, kind: str, **params: Any) -> None:
    """Build one extreme terrain so that the terrain's own checks apply to the ranges."""
    try:
        make_terrain(kind, **params)
    except ValueError as err:
        raise ValueError(f"{owner}: {err}") from err


@dataclass(frozen=True)
class TerrainRandomization:
    """Which terrains episodes get (ranges are ``(easiest, hardest)``, module docstring).

    Attributes:
        weights: relative weight of each kind drawn (keys among ``TERRAIN_KINDS``,
            values >= 0, not all 0); a kind left out is never drawn.
        amplitude_m: height-field relief, largest |height| (m), in [0, 5].
        feature_sizes_m: height-field feature sizes (m), one drawn uniformly.
        seeds: the pool of height-field seeds: ``first_seed + k``, k uniform in
            [0, seeds); each seed and feature size is summed once per process and
            rescaled after (``srb_env.terrain.WAVE_SUM_CACHE_SIZE``).
        first_seed: the pool's first seed (the default keeps clear of seed 0, the
            robustness tables' terrain).
        slope_deg: slope angle magnitude (deg), in [0, 60); up or down at random.
        rise_m: stair rise magnitude (m), in (0, 0.5]; up or down at random.
        run_m: stair tread depth (m), in [0.1, 5].
        stairs_ahead_m: distance from the start to the first riser (m), >= 0.3.
        n_steps: steps per flight, >= 1 (then a landing).
        down_probability: chance that a slope or a flight of stairs goes down.
    """

    weights: dict[str, float] = field(
        default_factory=lambda: {"flat": 1.0, "heightfield": 1.0, "slope": 1.0, "stairs": 1.0}
    )
    amplitude_m: Range = (0.0, 1.0)
    feature_sizes_m: tuple[float, ...] = (4.0, 2.0)
    seeds: int = 16
    first_seed: int = 1000
    slope_deg: Range = (0.0, 25.0)
    rise_m: Range = (0.05, 0.30)
    run_m: Range = (0.4, 0.25)
    stairs_ahead_m: Range = (2.0, 1.0)
    n_steps: int = 20
    down_probability: float = 0.5

    def __post_init__(self) -> None:
        owner = "randomize.terrain"
        self._check_weights(owner)
        for name, low, high in (
            ("amplitude_m", 0.0, 5.0),
            ("slope_deg", 0.0, 59.9),
            ("rise_m", 1e-3, 0.5),
            ("run_m", 0.1, 5.0),
            ("stairs_ahead_m", 0.3, 100.0),
        ):
            object.__setattr__(self, name, _pair(owner, name, getattr(self, name), low, high))
        for name, low in (("seeds", 1), ("first_seed", 0), ("n_steps", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{owner}.{name} must be an integer >= {low}, got {value!r}")
        if not (
            isinstance(self.down_probability, int | float) and 0.0 <= self.down_probability <= 1.0
        ):
            raise ValueError(
                f"{owner}.down_probability must be in [0, 1], got {self.down_probability!r}"
            )
        sizes = self.feature_sizes_m
        if not isinstance(sizes, list | tuple) or not sizes:
            raise ValueError(f"{owner}.feature_sizes_m must be a non-empty list, got {sizes!r}")
        object.__setattr__(self, "feature_sizes_m", tuple(float(s) for s in sizes))
        for size in self.feature_sizes_m:
            _check_terrain(
                f"{owner}.feature_sizes_m", "heightfield", feature_size_m=size, n_modes=1
            )

    def _check_weights(self, owner: str) -> None:
        weights = self.weights
        if not isinstance(weights, dict) or not weights:
            raise ValueError(f"{owner}.weights must be a table of kind: weight, got {weights!r}")
        unknown = sorted(set(weights) - set(TERRAIN_KINDS))
        if unknown:
            raise ValueError(f"{owner}.weights: unknown kind(s) {unknown}; valid: {TERRAIN_KINDS}")
        values = {k: float(v) for k, v in weights.items()}
        if not all(math.isfinite(v) and v >= 0 for v in values.values()) or not sum(
            values.values()
        ):
            raise ValueError(f"{owner}.weights must be >= 0 and not all 0, got {weights!r}")
        object.__setattr__(self, "weights", values)

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON values; ``TerrainRandomization(**to_dict())`` is equal."""
        return _json(self)


@dataclass(frozen=True)
class PushRandomization:
    """Which pushes episodes get: one schedule per episode (ranges ``(easiest, hardest)``),
    each push of it in a new random horizontal direction.

    Attributes:
        force_n: force magnitude (N), in [0, 5000].
        duration_s: how long a push lasts (s), in [0.01, 2].
        interval_s: time between push starts (s), in [0.1, 100].
        points: where the pushes act, one drawn per episode: names of
            ``srb_env.task.push.PUSH_POINTS_M`` (body, head, arm, leg).
    """

    force_n: Range = (0.0, 600.0)
    duration_s: Range = (0.1, 0.3)
    interval_s: Range = (3.0, 1.5)
    points: tuple[str, ...] = tuple(PUSH_POINTS_M)

    def __post_init__(self) -> None:
        owner = "randomize.pushes"
        for name, low, high in (
            ("force_n", 0.0, 5000.0),
            ("duration_s", 0.01, 2.0),
            ("interval_s", 0.1, 100.0),
        ):
            object.__setattr__(self, name, _pair(owner, name, getattr(self, name), low, high))
        points = self.points
        if (
            not isinstance(points, list | tuple)
            or not points
            or not set(points) <= set(PUSH_POINTS_M)
        ):
            raise ValueError(
                f"{owner}.points must be a non-empty list of {list(PUSH_POINTS_M)}, got {points!r}"
            )
        object.__setattr__(self, "points", tuple(points))

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON values; ``PushRandomization(**to_dict())`` is equal."""
        return _json(self)


def _json(record: Any) -> dict[str, Any]:
    return {
        k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(record).items()
    }


@dataclass(frozen=True)
class EpisodeRandomization:
    """What each episode draws (the env's ``randomize`` keyword; docs/robustness.md,
    "Training for the environments").

    Attributes:
        level: curriculum level in [0, 1] scaling every range (module docstring).
        terrain: terrains to draw (:class:`TerrainRandomization` or a dict of its
            fields), or None: the env's ``terrain`` stays.
        pushes: pushes to draw (:class:`PushRandomization` or a dict), or None: the
            env's ``pushes`` stay.
        reset_noise: scale of the start state's noise, ``(easiest, hardest)`` in [0, 2]
            (per axis up to scale x ``NOISE_ROTATION_RAD``, ``NOISE_LINEAR_VELOCITY_MPS``,
            ``NOISE_ANGULAR_VELOCITY_RADPS``); ``[0, 0]``: none.
        reset_shift_m: how far the start COM is moved horizontally off the reference's
            while the feet stay where the reference has them, ``(easiest, hardest)`` in
            [0, 0.5] m: each episode draws a reach in this range and moves the COM by up
            to it along world x and y (uniform each); ``[0, 0]`` (default): none, and
            nothing drawn (a body that starts ahead of or behind its feet, as after a
            landing with speed to spare).

    Raises:
        ValueError, TypeError: a bad value or an unknown key, named as
            ``randomize.<field>``.
    """

    level: float = 1.0
    terrain: TerrainRandomization | None = field(default_factory=TerrainRandomization)
    pushes: PushRandomization | None = field(default_factory=PushRandomization)
    reset_noise: Range = (0.0, 0.5)
    reset_shift_m: Range = (0.0, 0.0)

    def __post_init__(self) -> None:
        level = self.level
        if isinstance(level, bool) or not isinstance(level, int | float) or not 0 <= level <= 1:
            raise ValueError(f"randomize.level must be a number in [0, 1], got {level!r}")
        object.__setattr__(self, "level", float(level))
        for name, record in (("terrain", TerrainRandomization), ("pushes", PushRandomization)):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, from_fields(record, value, f"randomize.{name}"))
            elif value is not None and not isinstance(value, record):
                raise TypeError(
                    f"randomize.{name} must be None or a table of {record.__name__} fields, "
                    f"got {value!r}"
                )
        noise = _pair("randomize", "reset_noise", self.reset_noise, 0.0, 2.0)
        object.__setattr__(self, "reset_noise", noise)
        shift = _pair("randomize", "reset_shift_m", self.reset_shift_m, 0.0, MAX_RESET_SHIFT_M)
        object.__setattr__(self, "reset_shift_m", shift)

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> EpisodeRandomization:
        """Build from a dict of the fields; unknown keys raise, listing the valid ones."""
        return from_fields(cls, config, "randomize")

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON values; ``from_config(to_dict())`` is equal."""
        return {
            "level": self.level,
            "terrain": None if self.terrain is None else self.terrain.to_dict(),
            "pushes": None if self.pushes is None else self.pushes.to_dict(),
            "reset_noise": list(self.reset_noise),
            "reset_shift_m": list(self.reset_shift_m),
        }

    def at_level(self, level: float) -> EpisodeRandomization:
        """A copy at curriculum ``level`` (validated)."""
        return dataclasses.replace(self, level=level)


@dataclass(frozen=True)
class EpisodeSample:
    """One episode's draw.

    Attributes:
        level: the curriculum level it was drawn at.
        terrain: the terrain's kind and drawn parameters (``make_terrain`` keywords; the
            others are the kind's defaults), or None (not drawn).
        pushes: the push schedule, or None (not drawn).
        push_point: the name of its point of application (``PUSH_POINTS_M``), or None.
        reset_noise: the noise scale drawn.
        perturbation: the start state's change.
    """

    level: float
    terrain: dict[str, Any] | None
    pushes: PushSchedule | None
    push_point: str | None
    reset_noise: float
    perturbation: StatePerturbation

    def settings(self) -> dict[str, Any]:
        """The reset options this draw sets (``terrain``, ``pushes``)."""
        out: dict[str, Any] = {}
        if self.terrain is not None:
            out["terrain"] = self.terrain
        if self.pushes is not None:
            out["pushes"] = self.pushes
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON values: the reset ``info["randomization"]`` and the rollout file's
        ``meta["randomization"]``."""
        return {
            "level": self.level,
            "terrain": self.terrain,
            "pushes": None if self.pushes is None else self.pushes.to_dict(),
            "push_point": self.push_point,
            "reset_noise": self.reset_noise,
            "perturbation": {
                k: np.asarray(v).tolist() for k, v in self.perturbation._asdict().items()
            },
        }


def sample_terrain(
    spec: TerrainRandomization, level: float, rng: np.random.Generator, start_xy_m: np.ndarray
) -> dict[str, Any]:
    """The kind and drawn parameters of a terrain (``make_terrain``'s keywords; the rest
    are the kind's defaults) from ``spec`` at ``level``, level at ``start_xy_m`` (the
    episode's start, (2,) m)."""
    kinds = [k for k in TERRAIN_KINDS if k in spec.weights]
    weights = np.array([spec.weights[k] for k in kinds])
    kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    return {"kind": kind, **_TERRAIN_DRAWS[kind](spec, level, rng, np.asarray(start_xy_m, float))}


def _sign(spec: TerrainRandomization, rng: np.random.Generator) -> float:
    return -1.0 if rng.random() < spec.down_probability else 1.0


def _heightfield(spec, level, rng, start_xy_m) -> dict[str, Any]:
    return {
        "amplitude_m": draw(rng, spec.amplitude_m, level),
        "feature_size_m": spec.feature_sizes_m[int(rng.integers(len(spec.feature_sizes_m)))],
        "seed": spec.first_seed + int(rng.integers(spec.seeds)),
        "flat_center_xy": (float(start_xy_m[0]), float(start_xy_m[1])),
    }


def _slope(spec, level, rng, start_xy_m) -> dict[str, Any]:
    return {"angle_deg": _sign(spec, rng) * draw(rng, spec.slope_deg, level)}


def _stairs(spec, level, rng, start_xy_m) -> dict[str, Any]:
    return {
        "rise_m": _sign(spec, rng) * draw(rng, spec.rise_m, level),
        "run_m": draw(rng, spec.run_m, level),
        "start_m": float(start_xy_m[0]) + draw(rng, spec.stairs_ahead_m, level),
        "n_steps": spec.n_steps,
    }


_TERRAIN_DRAWS = {
    "flat": lambda spec, level, rng, start_xy_m: {},
    "heightfield": _heightfield,
    "slope": _slope,
    "stairs": _stairs,
}


def sample_pushes(
    spec: PushRandomization, level: float, rng: np.random.Generator
) -> tuple[PushSchedule, str]:
    """An episode's push schedule drawn from ``spec`` at ``level``, and its point's name."""
    force = draw(rng, spec.force_n, level)
    duration = draw(rng, spec.duration_s, level)
    interval = draw(rng, spec.interval_s, level)
    point = spec.points[int(rng.integers(len(spec.points)))]
    schedule = PushSchedule(
        force_n=force,
        duration_s=duration,
        interval_s=interval,
        direction="random",
        point_body_m=PUSH_POINTS_M[point],
    )
    return schedule, point


def sample_perturbation(scale: float, rng: np.random.Generator) -> StatePerturbation:
    """Reset noise at ``scale``: each entry uniform within +-scale times its unit."""
    units = np.array([NOISE_ROTATION_RAD, NOISE_LINEAR_VELOCITY_MPS, NOISE_ANGULAR_VELOCITY_RADPS])
    values = scale * units * rng.uniform(-1.0, 1.0, units.shape)
    return StatePerturbation(*values)


def sample_episode(
    spec: EpisodeRandomization, rng: np.random.Generator, start_xy_m: np.ndarray
) -> EpisodeSample:
    """One episode's terrain, pushes and reset noise drawn from ``spec`` with ``rng``, in
    that order (a part that is None draws nothing); ``start_xy_m``: (2,) where the
    episode starts (m)."""
    level = spec.level
    terrain = None if spec.terrain is None else sample_terrain(spec.terrain, level, rng, start_xy_m)
    pushes, point = (None, None) if spec.pushes is None else sample_pushes(spec.pushes, level, rng)
    scale = draw(rng, spec.reset_noise, level)
    perturbation = sample_perturbation(scale, rng)
    if spec.reset_shift_m[1] > 0:  # drawn only when asked for: other draws stay as they were
        reach_m = draw(rng, spec.reset_shift_m, level)
        shift_m = np.append(reach_m * rng.uniform(-1.0, 1.0, 2), 0.0)
        perturbation = perturbation._replace(position_m=shift_m)
    return EpisodeSample(level, terrain, pushes, point, scale, perturbation)
