"""Clip names and values: built-in names are never shadowed, out-of-bound values refused."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import pytest

import srb_env  # noqa: F401  (registers the envs)
from srb_env.commands.srb_ref import main as srb_ref_main
from srb_env.motion import MotionFormatError, load_motion
from srb_env.motion.deepmimic import deepmimic_clip_path
from srb_env.reference.cache import cache_dir


def test_a_file_named_like_a_built_in_clip_does_not_replace_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shutil.copy(deepmimic_clip_path("run"), tmp_path / "walk")  # a run clip saved as ./walk
    walk = deepmimic_clip_path("walk")
    assert load_motion("walk").source == str(walk)
    env = gym.make("SRBTrack-Walk-v0")
    assert env.unwrapped.motion.source == str(walk)
    env.close()
    with pytest.raises(ValueError, match="cannot tell the format"):
        load_motion("./walk")  # a path names a file, and a file needs its suffix
    shutil.copy(tmp_path / "walk", tmp_path / "walk.txt")
    assert load_motion("walk.txt").source == "walk.txt"
    (tmp_path / "walk").unlink()
    (tmp_path / "walk").mkdir()  # a folder of that name (srb-train --out walk)
    assert load_motion("walk").source == str(walk)


def _clip_with(tmp_path, frame: int, column: int, value: float):
    doc = json.loads(deepmimic_clip_path("walk").read_text())
    doc["Frames"][frame][column] = value
    path = tmp_path / "clip.txt"
    path.write_text(json.dumps(doc))
    return path


@pytest.mark.parametrize(
    ("column", "field"),
    [(2, "root position z"), (20, "right_knee angle")],  # file y is z-up z; knee after hip
)
def test_a_huge_value_is_refused_at_load_naming_file_frame_and_field(tmp_path, column, field):
    path = _clip_with(tmp_path, 5, column, 1e300)
    with pytest.raises(MotionFormatError, match=f"{path}: frame 5: {field} is -?1e\\+300"):
        load_motion(path)


def test_srb_ref_refuses_a_huge_value_and_caches_nothing(tmp_path, capsys):
    path = _clip_with(tmp_path, 5, 2, 1e300)
    assert srb_ref_main([str(path), "--out-dir", str(tmp_path / "plots")]) == 2
    assert "root position z is 1e+300" in capsys.readouterr().err
    assert not list(cache_dir().glob("clip-*.npz"))


def test_an_unwritable_cache_is_a_clear_error_before_the_work(tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("SRB_TRACK_CACHE", str(blocker))
    assert srb_ref_main(["walk", "--out-dir", str(tmp_path / "plots")]) == 2
    assert "reference cache ($SRB_TRACK_CACHE)" in capsys.readouterr().err
    assert not (tmp_path / "plots" / "walk.png").exists()
    assert srb_ref_main(["walk", "--no-cache", "--out-dir", str(tmp_path / "plots")]) == 0
    assert srb_ref_main(["walk", "--out-dir", str(blocker / "plots")]) == 2
    assert "--out-dir" in capsys.readouterr().err
