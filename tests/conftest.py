"""Shared fixtures: the DeepMimic character and clips, and an isolated reference cache."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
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


def copy_shipped_policy(name: str, folder: Path) -> Path:
    """A copy of the shipped policy ``name``'s file pair in ``folder`` (made here); its
    ``policy.json``."""
    from srb_env.locations import policies_dir

    folder.mkdir(exist_ok=True)
    for part in ("policy.json", "policy.npz"):
        shutil.copy(policies_dir() / name / part, folder / part)
    return folder / "policy.json"


def seeded_rollout(env, seed: int, steps: int) -> list[np.ndarray]:
    """Observations (and rewards) of up to ``steps`` seeded random-action steps of ``env``
    after ``reset(seed=seed)``: what determinism tests compare."""
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 10))
        out.append(np.append(obs, reward))
        if terminated or truncated:
            break
    return out
