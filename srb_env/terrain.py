"""Ground surfaces z = h(x, y) for the SRB simulation: flat, height field, slope, stairs.

Every terrain is a frozen dataclass of its parameters with vectorised queries

* ``height_m(xy)``: (..., 2) world x, y in m -> (...) ground height z in m;
* ``normal(xy)``: (..., 2) -> (..., 3) unit normal pointing up (n_z > 0),
  ``(-dh/dx, -dh/dy, 1) / norm``;

and a ``config()`` dict such that ``make_terrain(**terrain.config())`` rebuilds an equal
terrain (the stable identity stored with experiment configs).

Both queries are one compiled function, :func:`surface_point`, of the terrain's
``surface`` (a :class:`Surface`: kind code, parameters, grid), so the simulation's compiled
kernels read the same ground as the Python API, without a Python call per query.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, Protocol

import numpy as np
from numba import njit

from srb_env.compiled import inner_kernel

#: Kind codes of :class:`Surface`.
FLAT, SLOPE, STAIRS, HEIGHTFIELD = range(4)


class Surface(NamedTuple):
    """A terrain as compiled data: what :func:`surface_point` reads.

    Attributes:
        code: the kind (``FLAT``, ``SLOPE``, ``STAIRS`` or ``HEIGHTFIELD``).
        params: (P,) float parameters, laid out per kind (see :func:`surface_point`).
        grid_m: (n, n) height samples (m) of a height field; a (1, 1) dummy otherwise.
    """

    code: int
    params: np.ndarray
    grid_m: np.ndarray


class Terrain(Protocol):
    """What the simulation needs from a ground surface."""

    kind: ClassVar[str]

    @property
    def surface(self) -> Surface: ...

    def height_m(self, xy: np.ndarray) -> np.ndarray: ...

    def normal(self, xy: np.ndarray) -> np.ndarray: ...

    def config(self) -> dict[str, Any]: ...


def _as_xy(xy: np.ndarray) -> np.ndarray:
    arr = np.asarray(xy, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"xy must have shape (..., 2), got {arr.shape}")
    return arr


_NO_GRID = np.zeros((1, 1))
_NO_GRID.setflags(write=False)


class _SurfaceQueries:
    """The vectorised queries and ``config`` every terrain has, read from its ``surface``."""

    surface: Surface
    kind: ClassVar[str]

    def height_m(self, xy: np.ndarray) -> np.ndarray:
        """(...,) ground heights (m) at (..., 2) world x, y (m)."""
        xy = _as_xy(xy)
        heights, _ = surface_query(self.surface, xy.reshape(-1, 2))
        return heights.reshape(xy.shape[:-1])

    def normal(self, xy: np.ndarray) -> np.ndarray:
        """(..., 3) unit normals, pointing up, at (..., 2) world x, y (m)."""
        xy = _as_xy(xy)
        _, normals = surface_query(self.surface, xy.reshape(-1, 2))
        return normals.reshape((*xy.shape[:-1], 3))

    def config(self) -> dict[str, Any]:
        """Parameters with ``kind``; ``make_terrain(**config())`` rebuilds this terrain."""
        return _config_of(self)

    def _set_surface(self, code: int, params: list[float], grid_m: np.ndarray = _NO_GRID):
        params_array = np.array(params, dtype=float)
        params_array.setflags(write=False)
        object.__setattr__(self, "surface", Surface(code, params_array, grid_m))


def _config_of(terrain: Any) -> dict[str, Any]:
    params = {f.name: getattr(terrain, f.name) for f in dataclasses.fields(terrain) if f.init}
    return {
        "kind": terrain.kind,
        **{k: list(v) if isinstance(v, tuple) else v for k, v in params.items()},
    }


def _require(condition: bool, kind: str, name: str, message: str, value: Any) -> None:
    if not condition:
        raise ValueError(f"{kind} terrain: {name} {message}, got {value!r}")


@dataclass(frozen=True)
class FlatTerrain(_SurfaceQueries):
    """The plane z = height_offset_m (default 0)."""

    kind: ClassVar[str] = "flat"
    height_offset_m: float = 0.0

    def __post_init__(self) -> None:
        _require(
            math.isfinite(self.height_offset_m),
            self.kind,
            "height_offset_m",
            "must be finite",
            self.height_offset_m,
        )
        self._set_surface(FLAT, [self.height_offset_m])


@dataclass(frozen=True)
class SlopeTerrain(_SurfaceQueries):
    """An inclined plane through the origin: h = tan(angle) * (xy . d).

    Attributes:
        angle_deg: inclination in degrees, in (-60, 60); positive rises along d.
        uphill_yaw_deg: heading of d, degrees about +z from +x (0: uphill along +x).
    """

    kind: ClassVar[str] = "slope"
    angle_deg: float = 10.0
    uphill_yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        _require(
            math.isfinite(self.angle_deg) and -60.0 < self.angle_deg < 60.0,
            self.kind,
            "angle_deg",
            "must lie in (-60, 60) degrees",
            self.angle_deg,
        )
        _require(
            math.isfinite(self.uphill_yaw_deg),
            self.kind,
            "uphill_yaw_deg",
            "must be finite",
            self.uphill_yaw_deg,
        )
        yaw = math.radians(self.uphill_yaw_deg)
        grad = math.tan(math.radians(self.angle_deg))
        self._set_surface(SLOPE, [grad * math.cos(yaw), grad * math.sin(yaw)])


@dataclass(frozen=True)
class StairsTerrain(_SurfaceQueries):
    """Straight stairs: flat before ``start_m``, then treads of depth ``run_m``.

    Along the unit direction d (heading ``yaw_deg``), with s = xy . d, the height is
    ``rise_m * k`` on tread k = floor((s - start_m) / run_m) + 1, clipped to
    [0, n_steps]; the flight ends in a landing at the top. The risers are vertical, so the
    height is piecewise constant and the normal is the tread's, (0, 0, 1), everywhere
    (on a riser, a point belongs to the tread it starts).

    Attributes:
        rise_m: step height (m), non-zero, |rise_m| <= 0.5; negative goes downstairs.
        run_m: tread depth (m), in [0.1, 5].
        start_m: distance along d of the first riser (m).
        yaw_deg: heading of d, degrees about +z from +x.
        n_steps: number of steps, >= 1.
    """

    kind: ClassVar[str] = "stairs"
    rise_m: float = 0.15
    run_m: float = 0.3
    start_m: float = 2.0
    yaw_deg: float = 0.0
    n_steps: int = 10

    def __post_init__(self) -> None:
        _require(
            math.isfinite(self.rise_m) and self.rise_m != 0 and abs(self.rise_m) <= 0.5,
            self.kind,
            "rise_m",
            "must be non-zero with |rise_m| <= 0.5 m",
            self.rise_m,
        )
        _require(
            math.isfinite(self.run_m) and 0.1 <= self.run_m <= 5.0,
            self.kind,
            "run_m",
            "must lie in [0.1, 5] m",
            self.run_m,
        )
        _require(math.isfinite(self.start_m), self.kind, "start_m", "must be finite", self.start_m)
        _require(math.isfinite(self.yaw_deg), self.kind, "yaw_deg", "must be finite", self.yaw_deg)
        _require(
            isinstance(self.n_steps, int | np.integer) and self.n_steps >= 1,
            self.kind,
            "n_steps",
            "must be an integer >= 1",
            self.n_steps,
        )
        yaw = math.radians(self.yaw_deg)
        self._set_surface(
            STAIRS,
            [math.cos(yaw), math.sin(yaw), self.start_m, self.run_m, self.rise_m, self.n_steps],
        )


@dataclass(frozen=True)
class HeightFieldTerrain(_SurfaceQueries):
    """Seeded smooth random terrain sampled on a grid, interpolated by Catmull-Rom bicubics.

    The grid holds a sum of ``n_modes`` random plane waves (seeded directions, phases,
    and wavelengths uniform in [feature_size_m, 2 feature_size_m]), rescaled so that the
    largest |height| on the grid is ``amplitude_m``, then blended to zero within
    ``flat_radius_m`` of ``flat_center_xy`` (a smoothstep over the next
    ``feature_size_m``; 0 disables it), so an episode can start on level ground (exactly
    level within ``flat_radius_m`` less the interpolation's 2-cell stencil); the blend only
    lowers |height|, so ``amplitude_m`` is an upper bound. Between samples the
    surface is the Catmull-Rom bicubic interpolant, which is C1: heights and normals are
    continuous and the normals come from the interpolant's exact gradient. Outside the
    extent the edge values are held (zero slope across the border).

    Attributes:
        amplitude_m: largest |height| (m), in [0, 5].
        feature_size_m: shortest wavelength of the noise (m), > 2 grid cells.
        seed: random seed; equal seeds give bit-identical terrains.
        extent_m: (x, y) side lengths of the grid (m), centred on ``center_xy``.
        resolution: samples per side (the authors: 256 over 48 m).
        center_xy: world (x, y) of the grid centre (m).
        flat_radius_m: radius of the level disc (m), >= 0.
        flat_center_xy: world (x, y) of the level disc's centre (m).
        n_modes: number of plane waves, >= 1.
    """

    kind: ClassVar[str] = "heightfield"
    amplitude_m: float = 0.3
    feature_size_m: float = 4.0
    seed: int = 0
    extent_m: tuple[float, float] = (48.0, 48.0)
    resolution: int = 256
    center_xy: tuple[float, float] = (0.0, 0.0)
    flat_radius_m: float = 1.0
    flat_center_xy: tuple[float, float] = (0.0, 0.0)
    n_modes: int = 32

    def __post_init__(self) -> None:
        k = self.kind
        for name in ("extent_m", "center_xy", "flat_center_xy"):
            value = tuple(float(v) for v in getattr(self, name))
            _require(
                len(value) == 2 and all(map(math.isfinite, value)),
                k,
                name,
                "must be 2 finite numbers",
                value,
            )
            object.__setattr__(self, name, value)
        _require(
            math.isfinite(self.amplitude_m) and 0.0 <= self.amplitude_m <= 5.0,
            k,
            "amplitude_m",
            "must lie in [0, 5] m",
            self.amplitude_m,
        )
        _require(
            isinstance(self.resolution, int | np.integer) and self.resolution >= 4,
            k,
            "resolution",
            "must be an integer >= 4",
            self.resolution,
        )
        _require(
            all(e > 0 for e in self.extent_m), k, "extent_m", "must be positive", self.extent_m
        )
        cell = max(self.extent_m) / (self.resolution - 1)
        _require(
            math.isfinite(self.feature_size_m) and self.feature_size_m > 2 * cell,
            k,
            "feature_size_m",
            f"must exceed 2 grid cells ({2 * cell:.3g} m)",
            self.feature_size_m,
        )
        _require(
            math.isfinite(self.flat_radius_m) and self.flat_radius_m >= 0,
            k,
            "flat_radius_m",
            "must be >= 0",
            self.flat_radius_m,
        )
        _require(
            isinstance(self.seed, int | np.integer), k, "seed", "must be an integer", self.seed
        )
        _require(
            isinstance(self.n_modes, int | np.integer) and self.n_modes >= 1,
            k,
            "n_modes",
            "must be an integer >= 1",
            self.n_modes,
        )
        (ex, ey), (cx, cy), n = self.extent_m, self.center_xy, self.resolution
        self._set_surface(
            HEIGHTFIELD,
            [cx - ex / 2, cy - ey / 2, ex / (n - 1), ey / (n - 1), cx, cy, ex / 2, ey / 2],
            self._sample_grid(),
        )

    @property
    def grid_m(self) -> np.ndarray:
        """(resolution, resolution) heights (m), indexed [ix, iy]; read-only."""
        return self.surface.grid_m

    def _sample_grid(self) -> np.ndarray:
        waves, peak = _wave_sum(
            self.seed,
            self.feature_size_m,
            self.extent_m,
            self.resolution,
            self.center_xy,
            self.n_modes,
        )
        grid = waves * (self.amplitude_m / peak if peak > 0 else 0.0)
        if self.flat_radius_m > 0:
            # The blend is exactly 1 from flat_radius_m + feature_size_m on: only the
            # samples within that square of the level disc's centre are blended.
            xs, ys = _grid_axes(self.extent_m, self.resolution, self.center_xy)
            (fx, fy), reach = self.flat_center_xy, self.flat_radius_m + self.feature_size_m
            ix, iy = (
                np.flatnonzero(np.abs(xs - fx) < reach),
                np.flatnonzero(np.abs(ys - fy) < reach),
            )
            if ix.size and iy.size:
                dist = np.hypot(xs[ix, None] - fx, ys[None, iy] - fy)
                t = np.clip((dist - self.flat_radius_m) / self.feature_size_m, 0.0, 1.0)
                # smoothstep: C1 blend from level to rough
                grid[ix[0] : ix[-1] + 1, iy[0] : iy[-1] + 1] *= t * t * (3 - 2 * t)
        grid.setflags(write=False)
        return grid


def _grid_axes(
    extent_m: tuple[float, float], resolution: int, center_xy: tuple[float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """The x and y sample coordinates (m) of a height field's grid."""
    (ex, ey), (cx, cy) = extent_m, center_xy
    return (
        np.linspace(cx - ex / 2, cx + ex / 2, resolution),
        np.linspace(cy - ey / 2, cy + ey / 2, resolution),
    )


#: Height-field wave sums kept per process (each 8 resolution^2 bytes: 0.5 MB at 256);
#: episode randomisation draws its height fields from a pool of seeds, so that a reset
#: rescales a kept sum instead of summing the waves again (docs/robustness.md).
WAVE_SUM_CACHE_SIZE = 64


@functools.lru_cache(maxsize=WAVE_SUM_CACHE_SIZE)
def _wave_sum(
    seed: int,
    feature_size_m: float,
    extent_m: tuple[float, float],
    resolution: int,
    center_xy: tuple[float, float],
    n_modes: int,
) -> tuple[np.ndarray, float]:
    """A height field's (resolution, resolution) sum of ``n_modes`` seeded unit plane
    waves (read-only) and its largest |value|: the grid before scaling and blending."""
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(0.0, 2 * np.pi, n_modes)
    wavelength = rng.uniform(feature_size_m, 2 * feature_size_m, n_modes)
    phase = rng.uniform(0.0, 2 * np.pi, n_modes)
    wavevec = (2 * np.pi / wavelength)[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], 1)
    xs, ys = _grid_axes(extent_m, resolution, center_xy)
    grid = np.zeros((xs.size, ys.size))
    for (kx, ky), ph in zip(wavevec, phase, strict=True):
        grid += np.cos(kx * xs[:, None] + ky * ys[None, :] + ph)
    grid.setflags(write=False)
    return grid, float(np.abs(grid).max())


@njit(cache=True)
def surface_point(surface: Surface, x: float, y: float) -> tuple[float, float, float, float]:
    """Height h (m) and unit normal (nx, ny, nz) of a :class:`Surface` at world (x, y) (m).

    ``params`` per kind: FLAT (h0); SLOPE (gx, gy), h = gx x + gy y; STAIRS (dx, dy,
    start, run, rise, n), s = (x, y) . d, h = rise clip(floor((s - start) / run) + 1, 0,
    n); HEIGHTFIELD (x0, y0, hx, hy, cx, cy, half_x, half_y): grid origin, cell sizes,
    centre and half extents. The height field is the Catmull-Rom bicubic of its samples,
    its normal from the interpolant's exact gradient; outside the grid the clamped
    coordinate holds the edge value, and the surface is level there.
    """
    code, params, grid_m = surface.code, surface.params, surface.grid_m
    if code == FLAT:
        return params[0], 0.0, 0.0, 1.0
    if code == SLOPE:
        gx, gy = params[0], params[1]
        norm = math.sqrt(gx * gx + gy * gy + 1.0)
        return gx * x + gy * y, -gx / norm, -gy / norm, 1.0 / norm
    if code == STAIRS:
        along = x * params[0] + y * params[1]
        step = min(max(math.floor((along - params[2]) / params[3]) + 1.0, 0.0), params[5])
        return params[4] * step, 0.0, 0.0, 1.0
    n = grid_m.shape[0]
    u = min(max((x - params[0]) / params[2], 0.0), n - 1.0)
    v = min(max((y - params[1]) / params[3], 0.0), n - 1.0)
    iu, iv = min(math.floor(u), n - 2), min(math.floor(v), n - 2)
    wu, du = _catmull_rom(u - iu)
    wv, dv = _catmull_rom(v - iv)
    height = dh_du = dh_dv = 0.0
    for a in range(4):
        row = min(max(iu - 1 + a, 0), n - 1)
        for b in range(4):
            sample = grid_m[row, min(max(iv - 1 + b, 0), n - 1)]
            height += wu[a] * wv[b] * sample
            dh_du += du[a] * wv[b] * sample
            dh_dv += wu[a] * dv[b] * sample
    dh_dx = 0.0 if abs(x - params[4]) > params[6] else dh_du / params[2]
    dh_dy = 0.0 if abs(y - params[5]) > params[7] else dh_dv / params[3]
    norm = math.sqrt(dh_dx * dh_dx + dh_dy * dh_dy + 1.0)
    return height, -dh_dx / norm, -dh_dy / norm, 1.0 / norm


@inner_kernel
def _catmull_rom(t: float) -> tuple[tuple[float, float, float, float], tuple[float, ...]]:
    """Catmull-Rom weights of samples -1, 0, 1, 2 at fraction t in [0, 1], and d/dt."""
    t2, t3 = t * t, t * t * t
    weights = (
        0.5 * (-t3 + 2 * t2 - t),
        0.5 * (3 * t3 - 5 * t2 + 2),
        0.5 * (-3 * t3 + 4 * t2 + t),
        0.5 * (t3 - t2),
    )
    slopes = (
        0.5 * (-3 * t2 + 4 * t - 1),
        0.5 * (9 * t2 - 10 * t),
        0.5 * (-9 * t2 + 8 * t + 1),
        0.5 * (3 * t2 - 2 * t),
    )
    return weights, slopes


@inner_kernel
def surface_query(surface: Surface, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heights (K,) in m and unit normals (K, 3) of a :class:`Surface` at (K, 2) points."""
    heights = np.empty(xy.shape[0])
    normals = np.empty((xy.shape[0], 3))
    for k in range(xy.shape[0]):
        h, nx, ny, nz = surface_point(surface, xy[k, 0], xy[k, 1])
        heights[k] = h
        normals[k, 0], normals[k, 1], normals[k, 2] = nx, ny, nz
    return heights, normals


_TERRAINS: dict[str, type] = {
    cls.kind: cls for cls in (FlatTerrain, HeightFieldTerrain, SlopeTerrain, StairsTerrain)
}


def terrain_parameters(kind: str) -> tuple[str, ...]:
    """Names of the parameters ``make_terrain`` accepts for ``kind``."""
    return tuple(f.name for f in dataclasses.fields(_TERRAINS[kind]) if f.init)


def make_terrain(kind: str, **params: Any) -> Terrain:
    """Build a terrain by kind name; ``make_terrain(**t.config())`` reproduces ``t``.

    Args:
        kind: one of "flat", "heightfield", "slope", "stairs".
        **params: that kind's parameters (see its class); lists are accepted for pairs.

    Raises:
        ValueError: unknown kind or parameter (the message lists the valid ones), or a
            bad value (the message names the parameter).
    """
    if kind not in _TERRAINS:
        valid = "; ".join(f"{k}({', '.join(terrain_parameters(k))})" for k in sorted(_TERRAINS))
        raise ValueError(f"unknown terrain kind {kind!r}; valid kinds and parameters: {valid}")
    allowed = terrain_parameters(kind)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(
            f"{kind} terrain: unknown parameter(s) {unknown}; valid parameters: {list(allowed)}"
        )
    return _TERRAINS[kind](**params)
