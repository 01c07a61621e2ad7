"""Shared fixtures: the DeepMimic character and clips, and an isolated reference cache."""

from __future__ import annotations

from pathlib import Path

import pytest

from srb_env.character import load_deepmimic_humanoid
from srb_env.motion import load_deepmimic_motion

#: A real CMU clip shipped as test data (tests/data/README.md).
CMU_BVH = Path(__file__).resolve().parent / "data" / "cmu_131_02_start_walk_stop.bvh"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SRB_TRACK_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="session")
def humanoid():
    return load_deepmimic_humanoid()


@pytest.fixture(scope="session", params=["walk", "run", "jump"])
def clip(request):
    return load_deepmimic_motion(request.param)


@pytest.fixture(scope="session")
def walk():
    return load_deepmimic_motion("walk")
