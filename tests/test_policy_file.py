"""Policy files: nothing unpickled, the same actions as the SB3 export, clear errors."""

from __future__ import annotations

import base64
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import srb_env  # noqa: F401  (registers the envs)
from srb_env.task.observation import OBS_NAMES
from tests.conftest import copy_shipped_policy
from trainers.cli import (
    eval_main,
    policy_settings_main,
    robustness_main,
    rollout_main,
    train_main,
)
from trainers.config import ConfigError
from trainers.policy import POLICY_DIR, Policy, UntrustedPickleError, resolve_policy
from trainers.policy_file import (
    PolicyFormatError,
    read_policy_file,
    write_policy_file,
    write_run_kwargs,
)

SHIPPED = ("walk", "run", "jump", "walk_push", "walk_env", "run_env")
TERRAIN = [i for i, name in enumerate(OBS_NAMES) if name.startswith("terrain_ahead")]


class _Touch:
    """Unpickles as ``open(path, "w")``: creates a marker file, as any code could run."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def _crafted_folder(folder: Path, marker: Path) -> Path:
    """A policy folder whose model.zip and vecnormalize.pkl create ``marker`` when
    unpickled (the model is the shipped walk with one booby-trapped field)."""
    folder.mkdir()
    with zipfile.ZipFile(POLICY_DIR / "walk" / "model.zip") as src:
        members = {name: src.read(name) for name in src.namelist()}
    data = json.loads(members["data"])
    trap = base64.b64encode(pickle.dumps(_Touch(marker))).decode()
    data["action_noise"] = {":type:": "<class 'object'>", ":serialized:": trap}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(folder / "model.zip", "w") as dst:
        for name, content in members.items():
            dst.writestr(name, content)
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_Touch(marker)))
    shutil.copy(POLICY_DIR / "walk" / "config.json", folder / "config.json")
    return folder


def test_a_crafted_policy_folder_executes_nothing(tmp_path, capsys):
    marker = tmp_path / "marker"
    folder = _crafted_folder(tmp_path / "crafted", marker)
    with pytest.raises(UntrustedPickleError, match="unpickling runs any code"):
        Policy.load(folder)
    assert eval_main([str(folder), "--episodes", "1", "--out", str(tmp_path / "e")]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert rollout_main([str(folder), "-o", str(tmp_path / "r.npz")]) == 2
    assert robustness_main([str(folder), "--out", str(tmp_path / "rb")]) == 2
    assert train_main(["--init-from", str(folder / "model.zip"), "--out", str(tmp_path / "t")]) == 2
    assert "unpickling runs any code" in capsys.readouterr().err
    assert not marker.exists()
    # With a policy file beside them, the pickles are never opened.
    for name in ("policy.json", "policy.npz"):
        shutil.copy(POLICY_DIR / "walk" / name, folder / name)
    assert Policy.load(folder).trained_on == ("SRBTrack-Walk-v0", {})
    assert Policy.load(folder / "model.zip").normalizer is not None
    out = tmp_path / "eval"
    assert eval_main([str(folder), "--episodes", "1", "--episode-s", "0.5", "--out", str(out)]) == 0
    assert not marker.exists()
    # The folder is no dud: trusting it runs its code.
    (folder / "policy.json").unlink()
    # The normaliser unpickles as the trap's file object, which has no statistics.
    with pytest.raises(AttributeError, match="obs_rms"):
        Policy.load(folder, trust_pickle=True)
    assert marker.exists()


def _terrain_observations(policy: Policy, n_steps: int) -> np.ndarray:
    """Observations of ``policy`` walking over a height field and down a slope."""
    observations = []
    for terrain in (
        {"kind": "heightfield", "amplitude_m": 0.2},
        {"kind": "slope", "angle_deg": -5.0},
    ):
        kwargs = {"terrain": terrain, "pushes": None, "randomize": None}
        env_id, kwargs = policy.env_for(None, kwargs)
        env = gym.make(env_id, **kwargs)
        obs, _ = env.reset(seed=3)
        for _ in range(n_steps):
            observations.append(obs)
            obs, _, terminated, truncated, _ = env.step(policy(obs, 10))
            if terminated or truncated:
                obs, _ = env.reset()
        env.close()
    return np.array(observations, dtype=np.float32)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_policy_gives_the_actions_of_its_plain_sb3_export(name):
    """PPO.load + VecNormalize.load of the shipped SB3 files and Policy.load of the policy
    file: the same normalised inputs and actions, on terrain (which only walk_env and
    run_env, trained with ``randomize``, saw: the others' terrain inputs never varied and
    are held at 0)."""
    policy = Policy.load(name)
    observations = _terrain_observations(policy, 300)
    assert np.ptp(observations[:, TERRAIN], axis=0).min() > 0.01  # the terrain samples vary
    env_id, kwargs = policy.trained_on
    venv = DummyVecEnv([lambda: gym.make(env_id, **kwargs)])
    normalizer = VecNormalize.load(str(POLICY_DIR / name / "vecnormalize.pkl"), venv)
    normalizer.training = False
    model = PPO.load(POLICY_DIR / name / "model.zip", device="cpu")
    sb3_inputs = normalizer.normalize_obs(observations)
    if "randomize" in kwargs:
        assert np.ptp(sb3_inputs[:, TERRAIN], axis=0).min() > 0.1  # read, not held
    else:
        np.testing.assert_array_equal(sb3_inputs[:, TERRAIN], 0.0)  # never varied in training
    np.testing.assert_allclose(
        np.array([policy.normalizer(o) for o in observations]), sb3_inputs, atol=1e-5
    )
    expected, _ = model.predict(sb3_inputs, deterministic=True)
    actual = np.array([policy(o, 10) for o in observations])
    # float32 both ways, summed in other orders (torch's batched matmul, numpy's per
    # observation): a few 1e-5 apart where the inputs are large
    np.testing.assert_allclose(actual, expected, atol=5e-5)
    venv.close()


def test_policy_file_round_trip_and_its_errors_are_named(tmp_path):
    source = read_policy_file(POLICY_DIR / "walk" / "policy.json")
    path = write_policy_file(tmp_path / "p.json", source)
    again = read_policy_file(path)
    for key, value in source.params.items():
        np.testing.assert_array_equal(again.params[key], value)
    np.testing.assert_array_equal(again.normalizer.var, source.normalizer.var)
    assert again.adam.keys() == source.params.keys()
    assert (again.env_id, again.samples) == (source.env_id, source.samples)

    doc = json.loads(path.read_text())
    npz = path.with_suffix(".npz")
    cases = {
        "format_version 3": {**doc, "format_version": 3},
        "field 'run_kwargs' is None": {k: v for k, v in doc.items() if k != "run_kwargs"},
        "field 'observation_size' is True": {**doc, "observation_size": True},
        "field 'env_id' is None": {k: v for k, v in doc.items() if k != "env_id"},
        "expected 'sb3-mlp-policy'": {**doc, "network": {**doc["network"], "activation": "relu"}},
        "do not match the network": {
            **doc,
            "network": {**doc["network"], "policy_hidden": [64, 64, 64]},
        },
    }
    for message, bad in cases.items():
        path.write_text(json.dumps(bad))
        with pytest.raises(PolicyFormatError, match=message):
            read_policy_file(path)
    path.write_text("{")
    with pytest.raises(PolicyFormatError, match="not a readable policy JSON"):
        read_policy_file(path)

    arrays = dict(np.load(npz, allow_pickle=False))
    arrays["normalizer/mean"][3] = np.nan
    with npz.open("wb") as f:
        np.savez(f, **arrays)
    path.write_text(json.dumps(doc))
    with pytest.raises(PolicyFormatError, match="come from different saves"):
        read_policy_file(path)
    write_policy_file(path, source)
    npz.unlink()
    with pytest.raises(PolicyFormatError, match=r"arrays file .* is missing"):
        read_policy_file(path)


def test_run_kwargs_play_over_the_training_keywords_and_leave_them_as_trained(tmp_path):
    path = copy_shipped_policy("walk_steer", tmp_path / "p")
    trained = json.loads((POLICY_DIR / "walk_steer" / "config.json").read_text())["env_kwargs"]
    policy = Policy.load(path)
    assert policy.trained_on == ("SRBTrack-Walk-v0", trained)  # pushes and all, as trained
    assert trained["pushes"] is not None
    assert policy.run_kwargs["pushes"] is None
    _, kwargs = policy.env_for(None, {"episode_s": 3.0})
    assert kwargs["pushes"] is None
    assert kwargs["phase_params"]["early_scale"] == 2.0
    assert kwargs["episode_s"] == 3.0
    assert kwargs["capture_gain"] == trained["capture_gain"]
    assert "pushes" not in policy.env_for("SRBTrack-Run-v0", {})[1]  # another env: none

    npz = path.with_suffix(".npz").read_bytes()
    write_run_kwargs(path, {"capture_gain": 0.2})
    assert path.with_suffix(".npz").read_bytes() == npz  # only the JSON is rewritten
    again = read_policy_file(path)
    assert again.env_kwargs == trained
    assert again.run_kwargs == {"capture_gain": 0.2}
    assert json.loads(path.read_text())["format_version"] == 2

    # A version 1 file held one env_kwargs, played as it is.
    doc = {k: v for k, v in json.loads(path.read_text()).items() if k != "run_kwargs"}
    path.write_text(json.dumps({**doc, "format_version": 1}))
    assert read_policy_file(path).run_kwargs == {}
    assert Policy.load(path).env_for(None, {})[1] == trained


def test_srb_policy_settings_shows_and_sets_the_run_kwargs_checking_them_first(tmp_path, capsys):
    path = copy_shipped_policy("jump_steer", tmp_path / "p")
    assert policy_settings_main([str(path)]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["run_kwargs"]["phase_params"]["stance_ahead_gain"] == 2.5
    assert "stance_ahead_gain" not in shown["env_kwargs"]["phase_params"]  # not trained with
    assert shown["plays_with"]["randomize"] is None

    before = path.read_text()
    assert policy_settings_main([str(path), "--run-kwargs", '{"kp_yaw": -1.0}']) == 2
    assert "kp_yaw" in capsys.readouterr().err
    assert path.read_text() == before
    assert policy_settings_main([str(tmp_path / "p"), "--run-kwargs", "{}"]) == 0
    assert json.loads(capsys.readouterr().out)["plays_with"] == shown["env_kwargs"]
    assert read_policy_file(path).run_kwargs == {}


def test_an_sb3_model_without_its_normaliser_is_refused(tmp_path):
    folder = tmp_path / "p"
    folder.mkdir()
    shutil.copy(POLICY_DIR / "walk" / "model.zip", folder)
    shutil.copy(POLICY_DIR / "walk" / "config.json", folder)
    with pytest.raises(ConfigError, match=r"normaliser vecnormalize\.pkl is missing"):
        Policy.load(folder, trust_pickle=True)
    (folder / "config.json").unlink()
    with pytest.raises(ConfigError, match=r"normaliser vecnormalize\.pkl is missing"):
        Policy.load(folder, trust_pickle=True)
    config = json.loads((POLICY_DIR / "walk" / "config.json").read_text())
    (folder / "config.json").write_text(json.dumps({**config, "normalize_obs": False}))
    assert Policy.load(folder, trust_pickle=True).normalizer is None  # said so: raw inputs
    # The policy file: a normaliser it names must be there.
    contents = read_policy_file(POLICY_DIR / "walk" / "policy.json")
    path = write_policy_file(folder / "policy.json", contents)
    arrays = dict(np.load(path.with_suffix(".npz"), allow_pickle=False))
    del arrays["normalizer/mean"]
    doc = json.loads(path.read_text())
    with path.with_suffix(".npz").open("wb") as f:
        np.savez(f, **arrays)
    import hashlib

    doc["arrays_sha256"] = hashlib.sha256(path.with_suffix(".npz").read_bytes()).hexdigest()
    path.write_text(json.dumps(doc))
    with pytest.raises(PolicyFormatError, match="'normalizer/mean' is missing"):
        Policy.load(folder)


def test_shipped_names_are_never_shadowed_by_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    copy_shipped_policy("run", tmp_path / "walk")
    assert resolve_policy("walk") == POLICY_DIR / "walk" / "policy.json"
    assert Policy.load("./walk").trained_on[0] == "SRBTrack-Run-v0"  # a path: the folder


def test_run_dir_without_a_final_model_uses_its_newest_checkpoint(tmp_path, capsys):
    """A run stopped at a time limit leaves no model.zip / policy.json: srb-eval and
    srb-rollout on its directory take the newest checkpoint (whose policy file names the
    run's env and keywords), and say so."""
    from trainers.policy import resolve_policy

    checkpoints = tmp_path / "checkpoints"
    checkpoints.mkdir()
    for steps in (900, 12000, 3000):
        (checkpoints / f"policy_{steps}.json").write_text("{}")
    (checkpoints / "policy_latest.json").write_text("{}")
    assert resolve_policy(tmp_path) == checkpoints / "policy_12000.json"
    assert "newest checkpoint" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError):
        resolve_policy(tmp_path / "checkpoints" / "nothing")
