"""Rollout files: exact round trip, and clear errors for every kind of bad file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from srb_env.rollout_file import (
    ROLLOUT_FORMAT_VERSION,
    Rollout,
    RolloutFormatError,
    load_rollout,
    one_controller,
    save_rollout,
)
from srb_env.sim.config import SimConfig
from srb_env.spatial import so3_exp
from srb_env.task.config import TaskConfig

ENV_CONFIG = {**SimConfig().to_dict(), **TaskConfig(pushes={"force_n": 50.0}).to_dict()}


def _rollout(n: int = 5, k: int = 2) -> Rollout:
    rng = np.random.default_rng(0)
    return Rollout(
        meta={
            "env": {"id": "SRBTrack-Walk-v0", "config": ENV_CONFIG},
            "motion": {"name": "walk"},
            "dt_s": 1 / 60,
            "controllers": [{"policy": None, "motion": {"name": "walk"}}],
        },
        time_s=np.arange(n) / 60,
        reference_time_s=np.arange(n) / 60,
        phase_rad=np.linspace(0, 1, n),
        com_pos_m=rng.normal(size=(n, 3)),
        rot=so3_exp(rng.normal(size=(n, 3))),
        lin_vel_mps=rng.normal(size=(n, 3)),
        ang_vel_radps=rng.normal(size=(n, 3)),
        foot_pos_m=rng.normal(size=(n, 2, 3)),
        foot_yaw_rad=rng.normal(size=(n, 2)),
        contact=rng.random((n, 2)) > 0.5,
        contact_points_m=rng.normal(size=(n, 2, k, 3)),
        contact_force_n=rng.normal(size=(n, 2, k, 3)),
        push_force_n=np.zeros((n, 3)),
        push_point_m=np.zeros((n, 3)),
        tracking_com_pos_m=rng.normal(size=(n, 3)),
        tracking_rot=so3_exp(rng.normal(size=(n, 3))),
        **one_controller(np.arange(n) / 60),
    )


def test_round_trip_is_exact(tmp_path):
    original = _rollout()
    loaded = load_rollout(save_rollout(tmp_path / "r.npz", original))
    assert loaded.meta == original.meta
    for name in ("com_pos_m", "contact", "contact_force_n", "rot"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
    assert loaded.contact.dtype == bool
    assert loaded.num_steps == 5
    # The env's whole configuration comes back, the push schedule included.
    assert loaded.env_config == ENV_CONFIG
    assert loaded.env_config["pushes"]["force_n"] == 50.0
    assert loaded.reference_anchor == "world"
    assert loaded.terrain_config["kind"] == "flat"


def test_any_file_name_holds_the_data(tmp_path):
    for name in ("r.NPZ", "rollout", "r.data"):
        loaded = load_rollout(save_rollout(tmp_path / name, _rollout()))
        assert loaded.num_steps == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.NPZ", "r.data", "rollout"]


def test_bad_shapes_and_values_are_named():
    good = _rollout()
    with pytest.raises(RolloutFormatError, match=r"field 'foot_yaw_rad' has shape \(5, 3\)"):
        Rollout(**{**good.__dict__, "foot_yaw_rad": np.zeros((5, 3))})
    nan = good.com_pos_m.copy()
    nan[3, 1] = np.nan
    with pytest.raises(RolloutFormatError, match="field 'com_pos_m' has a NaN or inf at step 3"):
        Rollout(**{**good.__dict__, "com_pos_m": nan})
    scaled = good.rot.copy()
    scaled[2] *= 1000.0
    with pytest.raises(RolloutFormatError, match="field 'rot' is not a rotation at step 2"):
        Rollout(**{**good.__dict__, "rot": scaled})
    mirrored = good.rot.copy()
    mirrored[4, :, 0] *= -1.0  # orthonormal, det -1
    with pytest.raises(RolloutFormatError, match=r"not a rotation at step 4.*det = -1"):
        Rollout(**{**good.__dict__, "rot": mirrored})
    with pytest.raises(RolloutFormatError, match="'config' with 'terrain'"):
        Rollout(**{**good.__dict__, "meta": {**good.meta, "env": {"kwargs": {}}}})


def test_other_version_truncated_and_foreign_files(tmp_path):
    path = save_rollout(tmp_path / "r.npz", _rollout())
    with np.load(path) as data:
        contents = dict(data)
    meta = json.loads(str(contents["meta"]))
    meta["format_version"] = 99
    contents["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "v99.npz", **contents)
    with pytest.raises(RolloutFormatError, match=r"v99\.npz: rollout format version 99"):
        load_rollout(tmp_path / "v99.npz")
    del contents["contact"]
    contents["meta"] = np.array(json.dumps({**meta, "format_version": ROLLOUT_FORMAT_VERSION}))
    np.savez(tmp_path / "missing.npz", **contents)
    with pytest.raises(RolloutFormatError, match=r"missing field\(s\) \['contact'\]"):
        load_rollout(tmp_path / "missing.npz")
    (tmp_path / "cut.npz").write_bytes(path.read_bytes()[:200])
    with pytest.raises(RolloutFormatError, match=r"cut\.npz: not a readable rollout file"):
        load_rollout(tmp_path / "cut.npz")
    contents["meta"] = np.array(json.dumps({**meta, "kind": "deltas"}))
    np.savez(tmp_path / "deltas.npz", **contents)
    with pytest.raises(RolloutFormatError, match="a 'deltas' file, expected a 'rollout' file"):
        load_rollout(tmp_path / "deltas.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(RolloutFormatError, match="no 'meta' entry"):
        load_rollout(tmp_path / "other.npz")
    with pytest.raises(FileNotFoundError, match=r"nope\.npz"):
        load_rollout(tmp_path / "nope.npz")
