"""DeepMimic JSON clips: conversion to z-up configurations and clear errors on bad files."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from srb_env.motion import MotionFormatError, load_deepmimic_motion
from srb_env.motion.deepmimic import DEEPMIMIC_FIELDS, DEEPMIMIC_FRAME_WIDTH
from srb_env.spatial import Y_UP_TO_Z_UP, quat_wxyz_to_matrix

unit_quats = (
    st.lists(st.floats(-1, 1), min_size=4, max_size=4)
    .filter(lambda q: np.linalg.norm(q) > 0.1)
    .map(lambda q: list(np.asarray(q) / np.linalg.norm(q)))
)


@st.composite
def frames(draw, n_min=2, n_max=5):
    n = draw(st.integers(n_min, n_max))
    out = []
    for _ in range(n):
        frame = [1 / 30, *draw(st.lists(st.floats(-3, 3), min_size=3, max_size=3))]
        for size in DEEPMIMIC_FIELDS[1:]:
            frame += draw(unit_quats) if size == 4 else [draw(st.floats(-3, 3))]
        out.append(frame)
    return out


def _write(tmp_path, doc) -> str:
    path = tmp_path / "clip.txt"
    path.write_text(json.dumps(doc))
    return str(path)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=frames())
def test_frames_convert_to_z_up(tmp_path, data):
    motion = load_deepmimic_motion(_write(tmp_path, {"Loop": "none", "Frames": data}))
    assert motion.q.shape == (len(data), 43)
    assert not motion.loop
    for frame, q in zip(data, motion.q, strict=True):
        np.testing.assert_allclose(q[:3], Y_UP_TO_Z_UP @ frame[1:4], atol=1e-12)
        root = pin.Quaternion(q[6], *q[3:6]).toRotationMatrix()
        expected = Y_UP_TO_Z_UP @ quat_wxyz_to_matrix(frame[4:8]) @ Y_UP_TO_Z_UP.T
        np.testing.assert_allclose(root, expected, atol=1e-9)
        assert q[19] == pytest.approx(-frame[20])  # right knee: sign flip (axis z -> -y)
    assert np.isfinite(motion.v).all()


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=frames(), where=st.data())
def test_corrupt_frames_name_the_frame(tmp_path, data, where):
    index = where.draw(st.integers(0, len(data) - 1))
    kind = where.draw(st.sampled_from(["short", "long", "nan", "quat"]))
    frame = data[index]
    if kind == "short":
        del frame[-1]
        match = f"frame {index} has {DEEPMIMIC_FRAME_WIDTH - 1} values"
    elif kind == "long":
        frame.append(0.0)
        match = f"frame {index} has {DEEPMIMIC_FRAME_WIDTH + 1} values"
    elif kind == "nan":
        frame[5] = float("nan")
        match = f"frame {index}: NaN"
    else:
        frame[4:8] = [2.0, 0.0, 0.0, 0.0]
        match = f"frame {index}: quaternion 1 has norm 2"
    path = tmp_path / "clip.txt"
    path.write_text(json.dumps({"Loop": "none", "Frames": data}).replace("NaN", "NaN"))
    with pytest.raises(MotionFormatError, match=match):
        load_deepmimic_motion(str(path))


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ("{", "not a readable DeepMimic JSON"),
        ({"Loop": "wrap"}, "missing the 'Frames' field"),
        ({"Loop": "wrap", "Frames": []}, "at least 2 frames"),
        ({"Loop": "sometimes", "Frames": []}, "'Loop' is 'sometimes'"),
    ],
)
def test_bad_documents_are_named(tmp_path, doc, match):
    path = tmp_path / "bad.txt"
    path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    with pytest.raises(MotionFormatError, match=match) as err:
        load_deepmimic_motion(str(path))
    assert str(path) in str(err.value)


def test_unknown_clip_name_lists_the_choices():
    with pytest.raises(ValueError, match=r"choose one of .*'walk'"):
        load_deepmimic_motion("moonwalk")


def test_shipped_clips_load(clip):
    assert clip.loop  # all three are marked "wrap"
    assert {"walk": 39, "run": 25, "jump": 107}[clip.name] == clip.num_frames
    assert clip.dt_s == pytest.approx(
        {"walk": 1 / 30, "run": 1 / 30, "jump": 1 / 60}[clip.name], rel=1e-3
    )
    assert np.isfinite(clip.v).all()
