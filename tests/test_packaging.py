"""The package's files: shipped data found from a checkout or an install (and by
``mmik --deltas NAME``), the wheel's contents, the dependency bounds, and the kernels
compiled once per stamp."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from mmik.cli import build_parser
from srb_env import kernel_warmup
from srb_env.locations import policies_dir
from srb_env.sim import contact_qp
from trainers.policy import POLICY_DIR

ROOT = Path(__file__).resolve().parents[1]


def test_the_shipped_policies_are_found_in_the_checkout():
    assert POLICY_DIR == policies_dir() == ROOT / "assets" / "policies"
    assert (policies_dir() / "walk" / "deltas.npz").is_file()


def test_mmik_deltas_are_a_file_or_a_shipped_policy_name(tmp_path, capsys):
    args = ["retarget", "r.npz", "-o", "o.npz", "--deltas"]
    parse = build_parser().parse_args
    assert parse([*args, "walk"]).deltas == policies_dir() / "walk" / "deltas.npz"
    assert parse([*args, str(tmp_path / "walk.NPZ")]).deltas == tmp_path / "walk.NPZ"  # a file
    with pytest.raises(SystemExit) as exit_:
        parse([*args, "no_such"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "'no_such' is neither a .npz file nor a shipped policy" in err
    assert "'walk'" in err


@pytest.mark.slow
def test_the_wheel_holds_every_shipped_file_and_the_license(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", tmp_path, ROOT],
        check=True,
    )
    (wheel,) = tmp_path.glob("srb_track-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {
        "srb_track_assets/" + p.relative_to(ROOT / "assets").as_posix()
        for p in (ROOT / "assets" / "policies").rglob("*")
        if p.is_file()
    }
    assert shipped
    assert shipped <= names, sorted(shipped - names)
    assert any(n.endswith(".dist-info/licenses/LICENSE") for n in names)
    assert "srb_env/locations.py" in names
    assert "trainers/policy.py" in names


def test_the_lowest_constraints_pin_the_lower_bounds():
    """scripts/constraints-lowest.txt pins every dependency at its lower bound (torch at
    the CPU build the scripts use)."""
    bounds = {}
    for requirement in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "dependencies"
    ]:
        name, spec = requirement.split(">=")
        bounds[name] = spec.split(",")[0]  # the lower bound of a range such as ">=1.0,<2"
    pins = dict(
        line.split("==")
        for line in (ROOT / "scripts" / "constraints-lowest.txt").read_text().splitlines()
        if line and not line.startswith("#")
    )
    assert pins.pop("torch") == "2.13.0"
    assert bounds.pop("torch") == "2.3"
    assert pins.keys() == bounds.keys()
    for name, bound in bounds.items():
        assert pins[name].split(".")[: len(bound.split("."))] == bound.split("."), name


def test_kernels_compile_once_per_stamp(tmp_path, monkeypatch):
    monkeypatch.setenv("SRB_TRACK_CACHE", str(tmp_path))
    kernel_warmup.ensure_compiled()  # the kernels are cached here: loads them, writes the stamp
    assert kernel_warmup.stamp_path().read_text() == kernel_warmup.kernels_stamp()

    def must_not_run():
        raise AssertionError("stepped an env although the stamp is current")

    monkeypatch.setattr(kernel_warmup, "_step_once", must_not_run)
    kernel_warmup.ensure_compiled()
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))  # another numba cache
    assert kernel_warmup.kernels_stamp() != kernel_warmup.stamp_path().read_text()


def test_the_compile_helper_compiles_the_argument_types_the_env_passes():
    """The start-up compile's helper process binds the task's and the contact QP's
    kernels to example arguments of its own making: they must be the env's types, or the
    main process would compile those kernels again (from a warm cache here: fast)."""
    code = """
import gymnasium as gym, numpy as np
from srb_env import compiled, kernel_warmup
from srb_env.sim.contact_qp_kernels import contact_outputs, prepare_qp
from srb_env.sim.friction_geometry import stance_maps
from srb_env.task.outputs import step_outputs
kernels = (step_outputs, prepare_qp, stance_maps, contact_outputs)
kernel_warmup._helper_share()
helper = [list(k.signatures) for k in kernels]
compiled.DEFERRED.clear()
env = gym.make(kernel_warmup.WARMUP_ENV_ID)
env.reset(seed=0)
for _ in range(kernel_warmup.WARMUP_STEPS):
    env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
assert all(helper) and [list(k.signatures) for k in kernels] == helper, helper
"""
    env = {**os.environ, kernel_warmup.HELPER_ENV: "1", "PYTHONPATH": str(ROOT)}
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, check=True)


def test_pushes_add_no_kernel_specialisation():
    """A pushed step gives the QP kernels the argument types of an unpushed one: no
    compile mid-episode at the first push, nothing beyond the start-up compile."""
    env = gym.make("SRBTrack-Walk-v0", pushes={"times_s": (0.1,), "duration_s": 0.1})
    env.reset(seed=0)
    for _ in range(20):  # unpushed, pushed (6 steps from 0.1 s), unpushed
        env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
    assert len(contact_qp.prepare_qp.signatures) == 1  # the kernel the wrench is passed to


def test_ray_is_an_optional_extra_the_plain_install_does_not_pull():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not any(d.startswith("ray") for d in project["dependencies"])
    assert project["optional-dependencies"]["ray"][0].startswith("ray[rllib]")
    out = subprocess.run(
        [sys.executable, "-c", "import sys, trainers.train; print('ray' in sys.modules)"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    assert out.stdout.strip() == "False"  # srb-train's SB3 path imports no ray
