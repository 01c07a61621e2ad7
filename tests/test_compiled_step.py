"""The compiled env step (srb_env/envs/compiled_step.py) against the env's Python step:
the same trajectories bit for bit, the same infos, errors and fallbacks; and the batched
vector env stepping it against DummyVecEnv."""

from __future__ import annotations

import functools
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import srb_env  # noqa: F401  (registers the envs)
from srb_env.envs.compiled_step import unsupported_reason
from trainers.batched_vec_env import BatchedSubprocVecEnv
from trainers.envs import TRAINING_INFO_KEYS, make_env

#: Pushes every 0.5 s, strong enough with wild actions to end episodes early.
PUSHED = {"pushes": {"interval_s": 0.5, "force_n": 300.0}}
CASES = {
    "flat": {"episode_s": 2.0},
    "heightfield_pushed": {"terrain": "heightfield", "episode_s": 2.0, **PUSHED},
    # a bounded contact normal force (flat ground: the terrain's normal is vertical)
    "force_limited": {"episode_s": 2.0, "max_normal_force_n": 700.0, **PUSHED},
    # the capture term (it stands the 300 N pushes even with wild actions: push harder)
    "capture_pushed": {
        "episode_s": 2.0,
        "capture_gain": 1.0,
        "pushes": {"interval_s": 0.5, "force_n": 900.0},
    },
    # the body anchor with a bounded pull back to the clip's path (the pushes move the
    # body further than the pull's length from the path)
    "path_pull": {
        "episode_s": 2.0,
        "reference_anchor": "body",
        "path_pull_m": 0.1,
        **PUSHED,
    },
    # the yaw row of the QP's cost weighed less, under off-centre (arm) shoves
    "yaw_weighted": {
        "episode_s": 2.0,
        "qp_yaw_weight": 0.2,
        "pushes": {"interval_s": 0.5, "force_n": 300.0, "point_body_m": (0.0, -0.2, 0.25)},
    },
    # the PD law's yaw row stiffer than the rest, under off-centre (arm) shoves
    "yaw_gains": {
        "episode_s": 2.0,
        "kp_yaw": 300.0,
        "kd_yaw": 50.0,
        "pushes": {"interval_s": 0.5, "force_n": 300.0, "point_body_m": (0.0, -0.2, 0.25)},
    },
    # the jump on jump_steer's clock (signed stride, ballistic flights, a standing
    # stance hurried when the body is ahead), pushed
    "jump_ballistic": {
        "episode_s": 2.0,
        "motion": "jump",
        "phase_params": {"signed_stride": True, "ballistic_flight": True, "stance_ahead_gain": 2.5},
        "pushes": {"interval_s": 0.5, "force_n": 100.0},
    },
    # the run with the take-off yaw rule, pushed
    "run_takeoff_yaw": {
        "episode_s": 2.0,
        "motion": "run",
        "takeoff_yaw_gain": 1.5,
        "pushes": {"interval_s": 0.5, "force_n": 100.0},
    },
    # every reset draws a terrain (a swap of the compiled surface), pushes and noise
    "randomized": {"episode_s": 2.0, "randomize": {"level": 1.0}},
    # a new push schedule at every reset, several pushes an episode: the compiled step
    # follows each episode's schedule, not its first episode's
    "randomized_pushes": {
        "episode_s": 1.0,
        "randomize": {
            "level": 1.0,
            "terrain": {"weights": {"flat": 1}},  # flat: no new surface, no rebinding
            "pushes": {"force_n": [300, 900], "duration_s": [0.1, 0.2], "interval_s": [0.4, 0.25]},
        },
    },
}


def _assert_same_info(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key, value in a.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, b[key], err_msg=key)
        else:
            assert value == b[key], key


def _flat(snapshot) -> dict:
    """A snapshot's fields, the reference's spread out (arrays and floats only)."""
    out = {k: v for k, v in snapshot._asdict().items() if k != "reference"}
    return {**out, **{f"reference.{k}": v for k, v in snapshot.reference._asdict().items()}}


def _pair(kwargs: dict, seed: int):
    envs = [gym.make("SRBTrack-Walk-v0", qp_solver="box", **kwargs) for _ in range(2)]
    starts = [env.reset(seed=seed) for env in envs]
    np.testing.assert_array_equal(starts[0][0], starts[1][0])
    return envs


@pytest.mark.parametrize("case", sorted(CASES))
def test_step_into_is_the_python_step_bit_for_bit(case):
    python, compiled = _pair(CASES[case], seed=7)
    assert unsupported_reason(compiled) is None
    rng = np.random.default_rng(1)
    row = np.zeros(python.observation_space.shape, np.float32)
    ends = {"terminated": 0, "truncated": 0}
    for step in range(400):
        # wild actions (clipped past +-1) end odd episodes; zero ones run to the limit
        amplitude = 1.6 if sum(ends.values()) % 2 else 0.0
        action = (amplitude * rng.uniform(-1, 1, 10)).astype(np.float32)
        obs, reward, terminated, truncated, info = python.step(action)
        r, te, tr, small = compiled.step_into(action, row)
        np.testing.assert_array_equal(row, obs, err_msg=f"step {step}")
        assert (r, te, tr) == (reward, terminated, truncated), step
        assert small["qp_fallback"] == info["qp_fallback"]
        if terminated or truncated:  # the full info at the end, then both reset
            _assert_same_info(small, info)
            ends["terminated" if terminated else "truncated"] += 1
            (obs, _), (obs_c, _) = python.reset(), compiled.reset()
            np.testing.assert_array_equal(obs, obs_c)
        else:
            assert small.keys() == {"qp_fallback"}
    assert ends["terminated"] >= 1, ends
    assert ends["truncated"] >= 1, ends
    _assert_same_info(_flat(python.snapshot()), _flat(compiled.snapshot()))


def test_full_info_on_every_step_when_asked():
    python, compiled = _pair(CASES["heightfield_pushed"], seed=3)
    row = np.zeros(python.observation_space.shape, np.float32)
    for step in range(40):  # the pushes at 0.5 s start inside: push_force_n in the info
        if step == 20:  # a heading command: the observation's and reward's target heading
            python.unwrapped.set_command(0.7), compiled.unwrapped.set_command(0.7)
        action = python.action_space.sample()
        *_, info = python.step(action)
        *_, info_c = compiled.step_into(action, row, full_info=True)
        _assert_same_info(info_c, info)
    assert np.any(info["push_force_n"])  # the push of 0.5-0.7 s acts at step 40


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"qp_solver": "osqp"}, "qp_solver"),
        ({"reference_anchor": "root"}, "root"),
        ({"obstacles": [{"kind": "box"}]}, "boxes"),
        ({"heading_commands": {}}, "heading schedule"),
    ],
)
def test_unsupported_settings_take_the_python_step(kwargs, reason):
    kwargs = {"qp_solver": "box", **kwargs}
    python, fallback = (gym.make("SRBTrack-Walk-v0", **kwargs) for _ in range(2))
    assert reason in unsupported_reason(fallback)
    python.reset(seed=0), fallback.reset(seed=0)
    row = np.zeros(python.observation_space.shape, np.float32)
    for _ in range(5):
        action = python.action_space.sample()
        obs, reward, *_, info = python.step(action)
        r, *_, info_f = fallback.step_into(action, row)
        np.testing.assert_array_equal(row, obs)
        assert r == reward
        _assert_same_info(info_f, info)  # the Python step's whole info


def test_played_clip_falls_back_until_the_reset():
    env = gym.make("SRBTrack-Walk-v0", qp_solver="box")
    env.reset(seed=0)
    assert unsupported_reason(env) is None
    env.unwrapped.set_gains(200.0, 20.0)
    assert "set_gains" in unsupported_reason(env)
    row = np.zeros(env.observation_space.shape, np.float32)
    *_, info = env.step_into(np.zeros(10, np.float32), row)
    assert "qp_status" in info  # the Python step
    env.reset(seed=0)
    assert unsupported_reason(env) is None


def test_bad_actions_are_refused_before_the_state_changes():
    env = gym.make("SRBTrack-Walk-v0", qp_solver="box", **PUSHED)
    env.reset(seed=0)
    before = env.unwrapped.snapshot()
    row = np.zeros(env.observation_space.shape, np.float32)
    bad = np.zeros(10, np.float32)
    bad[6] = np.nan
    with pytest.raises(ValueError, match=r"linear_velocity_offset_z\[6\]=nan"):
        env.step_into(bad, row)
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        env.step_into(np.zeros(9), row)
    with pytest.raises(ValueError, match=r"observation_out must be a contiguous \(31,\) float32"):
        env.step_into(np.zeros(10), np.zeros(31))
    after = env.unwrapped.snapshot()
    assert after.steps == 0
    assert after.reference_time_s == before.reference_time_s
    np.testing.assert_array_equal(after.com_pos_m, before.com_pos_m)


def test_the_default_osqp_path_does_not_import_the_compiled_step():
    code = (
        "import sys, gymnasium as gym, numpy as np, srb_env\n"
        "env = gym.make('SRBTrack-Walk-v0'); env.reset(seed=0)\n"
        "row = np.zeros(env.observation_space.shape, np.float32)\n"
        "env.step_into(np.zeros(10, np.float32), row)\n"
        "assert 'srb_env.envs.compiled_step' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def batched_and_dummy(
    seed: int, in_process: bool = False
) -> tuple[BatchedSubprocVecEnv, DummyVecEnv]:
    """Four monitored box walks (1 s episodes, pushes) in a ``BatchedSubprocVecEnv`` (two
    blocks, the first in this process if ``in_process``, training's info keys) and in a
    ``DummyVecEnv``, seeded alike."""
    kwargs = {"qp_solver": "box", "episode_s": 1.0, **PUSHED}
    make = functools.partial(make_env, "SRBTrack-Walk-v0", kwargs)
    batched_cls = functools.partial(
        BatchedSubprocVecEnv, n_workers=2, info_keys=TRAINING_INFO_KEYS, in_process=in_process
    )
    batched = make_vec_env(make, n_envs=4, seed=seed, vec_env_cls=batched_cls)
    return batched, make_vec_env(make, n_envs=4, seed=seed, vec_env_cls=DummyVecEnv)


@pytest.mark.parametrize("in_process", [False, True], ids=["processes", "first-block-in-process"])
def test_batched_vec_env_steps_the_compiled_env_as_dummy_vec_env_steps_the_python_one(
    in_process,
):
    batched, dummy = batched_and_dummy(seed=5, in_process=in_process)
    try:
        np.testing.assert_array_equal(batched.reset(), dummy.reset())
        rng = np.random.default_rng(2)
        episodes = 0
        for _ in range(90):  # 60-step episodes, and falls: auto-resets on all envs
            actions = (1.6 * rng.uniform(-1, 1, (4, 10))).astype(np.float32)
            ob, rb, db, ib = batched.step(actions)
            od, rd, dd, idd = dummy.step(actions)
            np.testing.assert_array_equal(ob, od)
            np.testing.assert_array_equal(rb, rd)
            np.testing.assert_array_equal(db, dd)
            for a, b in zip(ib, idd, strict=True):
                assert a.keys() == {k for k in TRAINING_INFO_KEYS if k in b}
                assert a["qp_fallback"] == b["qp_fallback"]
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
                if "episode" in b:
                    episodes += 1
                    assert (a["episode"]["r"], a["episode"]["l"]) == (
                        b["episode"]["r"],
                        b["episode"]["l"],
                    )
                    np.testing.assert_array_equal(
                        a["terminal_observation"], b["terminal_observation"]
                    )
        assert episodes >= 4
        assert batched.env_method("snapshot", indices=[3])[0].steps == (
            dummy.env_method("snapshot", indices=[3])[0].steps
        )
    finally:
        batched.close()
        dummy.close()
