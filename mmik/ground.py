"""The terrain's height under MMIK's poses, from a rollout's recorded terrain config."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from srb_env.terrain import make_terrain

#: z = h(xy): (..., 2) points in m to (...) heights in m.
GroundFn = Callable[[np.ndarray], np.ndarray]


def flat_ground(xy: np.ndarray) -> np.ndarray:
    """z = 0 everywhere."""
    return np.zeros(np.shape(xy)[:-1])


def ground_height_fn(terrain: dict[str, Any] | None) -> GroundFn:
    """z = h(x, y) of a rollout's terrain (its ``Terrain.config()``; None: flat at z = 0)."""
    if terrain is None:
        return flat_ground
    if terrain.get("kind") == "flat":  # one constant: no query per point
        offset = float(terrain.get("height_offset_m", 0.0))
        return lambda xy: np.full(np.shape(xy)[:-1], offset)
    params = dict(terrain)
    return make_terrain(params.pop("kind"), **params).height_m
