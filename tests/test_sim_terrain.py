"""Terrain queries: heights, normals, seeds, parameter validation, config round trip."""

import json

import numpy as np
import pytest

from srb_env.terrain import (
    FlatTerrain,
    HeightFieldTerrain,
    SlopeTerrain,
    StairsTerrain,
    make_terrain,
)

RNG = np.random.default_rng(1234)
XY = RNG.uniform(-20.0, 20.0, size=(400, 2))


def _fd_normals(terrain, xy, eps=1e-5):
    ex, ey = np.array([eps, 0.0]), np.array([0.0, eps])
    gx = (terrain.height_m(xy + ex) - terrain.height_m(xy - ex)) / (2 * eps)
    gy = (terrain.height_m(xy + ey) - terrain.height_m(xy - ey)) / (2 * eps)
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.parametrize(
    "terrain",
    [
        FlatTerrain(0.2),
        SlopeTerrain(angle_deg=25.0, uphill_yaw_deg=40.0),
        HeightFieldTerrain(amplitude_m=0.8, feature_size_m=3.0, seed=7),
    ],
    ids=lambda t: t.kind,
)
def test_normals_are_unit_and_match_finite_difference_gradient(terrain):
    normals = terrain.normal(XY)
    assert normals.shape == (len(XY), 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0, atol=1e-12)
    assert np.all(normals[:, 2] > 0)
    np.testing.assert_allclose(normals, _fd_normals(terrain, XY), atol=1e-6)


def test_queries_are_vectorised_over_leading_dims():
    terrain = HeightFieldTerrain(amplitude_m=0.5, seed=1)
    grid = XY.reshape(20, 20, 2)
    assert terrain.height_m(grid).shape == (20, 20)
    assert terrain.normal(grid).shape == (20, 20, 3)
    np.testing.assert_array_equal(terrain.height_m(grid).ravel(), terrain.height_m(XY))


def test_heightfield_is_deterministic_per_seed_and_differs_across_seeds():
    a = make_terrain("heightfield", amplitude_m=0.5, seed=3)
    b = make_terrain("heightfield", amplitude_m=0.5, seed=3)
    c = make_terrain("heightfield", amplitude_m=0.5, seed=4)
    np.testing.assert_array_equal(a.height_m(XY), b.height_m(XY))
    assert np.abs(a.height_m(XY) - c.height_m(XY)).max() > 0.1


def test_heightfield_amplitude_bound_level_start_and_interpolates_samples():
    t = HeightFieldTerrain(amplitude_m=0.6, feature_size_m=4.0, seed=2, flat_radius_m=1.5)
    assert np.abs(t.grid_m).max() <= 0.6 + 1e-12
    assert np.abs(t.grid_m).max() > 0.3  # the amplitude is actually used
    # Level within flat_radius_m minus the interpolation stencil (2 cells, 0.38 m).
    disc = RNG.uniform(-0.75, 0.75, size=(100, 2))
    np.testing.assert_allclose(t.height_m(disc), 0.0, atol=1e-12)
    np.testing.assert_allclose(t.normal(disc), np.tile([0.0, 0.0, 1.0], (100, 1)), atol=1e-12)
    # Catmull-Rom interpolates: at a grid node the height is the sample itself.
    xs = np.linspace(-24.0, 24.0, t.resolution)
    np.testing.assert_allclose(t.height_m(np.array([xs[200], xs[37]])), t.grid_m[200, 37])


def test_heightfield_holds_the_edge_value_outside_the_grid():
    t = HeightFieldTerrain(amplitude_m=0.5, seed=5, extent_m=(10.0, 10.0), resolution=64)
    inside, outside = np.array([4.999, 2.0]), np.array([30.0, 2.0])
    assert t.height_m(outside) == pytest.approx(t.height_m(np.array([5.0, 2.0])))
    assert abs(t.height_m(inside) - t.height_m(outside)) < 1e-2
    assert t.normal(outside)[0] == 0.0  # level across the border (x), still sloped in y


def test_slope_height_and_normal_angle():
    t = SlopeTerrain(angle_deg=30.0, uphill_yaw_deg=90.0)  # rises along +y
    assert t.height_m(np.array([5.0, 2.0])) == pytest.approx(2.0 * np.tan(np.radians(30.0)))
    n = t.normal(np.zeros(2))
    assert np.degrees(np.arccos(n[2])) == pytest.approx(30.0)
    assert n[1] < 0
    assert abs(n[0]) < 1e-15


def test_stairs_heights_and_tread_normals():
    t = StairsTerrain(rise_m=0.2, run_m=0.3, start_m=1.0, yaw_deg=180.0, n_steps=3)
    along = np.array([0.0, 0.99, 1.0, 1.29, 1.31, 1.61, 1.91, 5.0])  # distance along -x
    xy = np.stack([-along, np.full_like(along, 7.0)], -1)
    np.testing.assert_allclose(t.height_m(xy), [0, 0, 0.2, 0.2, 0.4, 0.6, 0.6, 0.6])
    np.testing.assert_array_equal(t.normal(xy), np.tile([0.0, 0.0, 1.0], (8, 1)))
    assert t.height_m(np.array([1.5, 0.0])) == 0.0  # behind the start: level ground


@pytest.mark.parametrize(
    "terrain",
    [
        FlatTerrain(),
        SlopeTerrain(12.0, 45.0),
        StairsTerrain(rise_m=-0.1, n_steps=4),
        HeightFieldTerrain(amplitude_m=0.4, seed=11, extent_m=(20.0, 30.0), resolution=64),
    ],
    ids=lambda t: t.kind,
)
def test_config_round_trips_through_json(terrain):
    config = json.loads(json.dumps(terrain.config()))
    rebuilt = make_terrain(**config)
    assert rebuilt == terrain
    np.testing.assert_array_equal(rebuilt.height_m(XY), terrain.height_m(XY))


@pytest.mark.parametrize(
    ("kind", "params", "name"),
    [
        ("slope", {"angle_deg": 60.0}, "angle_deg"),
        ("slope", {"angle_deg": -75.0}, "angle_deg"),
        ("heightfield", {"amplitude_m": -0.1}, "amplitude_m"),
        ("heightfield", {"feature_size_m": 0.1}, "feature_size_m"),
        ("heightfield", {"resolution": 2}, "resolution"),
        ("heightfield", {"extent_m": (0.0, 10.0)}, "extent_m"),
        ("heightfield", {"flat_radius_m": -1.0}, "flat_radius_m"),
        ("stairs", {"rise_m": 0.0}, "rise_m"),
        ("stairs", {"run_m": -0.3}, "run_m"),
        ("stairs", {"n_steps": 0}, "n_steps"),
        ("flat", {"height_offset_m": float("nan")}, "height_offset_m"),
    ],
)
def test_bad_values_raise_naming_the_parameter(kind, params, name):
    with pytest.raises(ValueError, match=name):
        make_terrain(kind, **params)


def test_unknown_kind_and_parameter_list_the_valid_ones():
    with pytest.raises(ValueError, match=r"flat.*heightfield.*slope.*stairs"):
        make_terrain("ice")
    with pytest.raises(ValueError, match=r"width.*rise_m.*run_m"):
        make_terrain("stairs", width=2.0)


def test_xy_shape_is_checked():
    with pytest.raises(ValueError, match="xy"):
        FlatTerrain().height_m(np.zeros(3))
