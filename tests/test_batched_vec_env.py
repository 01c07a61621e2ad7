"""BatchedSubprocVecEnv behaves exactly like DummyVecEnv over the same envs."""

from __future__ import annotations

import functools
import multiprocessing
from multiprocessing.shared_memory import SharedMemory

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from trainers.batched_vec_env import BatchedSubprocVecEnv
from trainers.envs import make_env


def _fns(n: int):
    return [functools.partial(make_env, "Pendulum-v1", {"max_episode_steps": 7}) for _ in range(n)]


def _step_alike(batched, dummy, actions: np.ndarray) -> tuple[np.ndarray, list, list]:
    """Both vector envs stepped on ``actions``: the same observations, rewards and dones
    (asserted); the dones and each side's infos."""
    ob, rb, db, ib = batched.step(actions)
    od, rd, dd, idd = dummy.step(actions)
    np.testing.assert_array_equal(ob, od)
    np.testing.assert_array_equal(rb, rd)
    np.testing.assert_array_equal(db, dd)
    return dd, ib, idd


@pytest.mark.parametrize("in_process", [False, True], ids=["processes", "first-block-in-process"])
def test_same_trajectories_as_dummy_vec_env(in_process):
    batched = BatchedSubprocVecEnv(_fns(5), n_workers=2, in_process=in_process)
    dummy = DummyVecEnv(_fns(5))
    try:
        for venv in (batched, dummy):
            venv.seed(123)
        obs_b, obs_d = batched.reset(), dummy.reset()
        np.testing.assert_array_equal(obs_b, obs_d)
        rng = np.random.default_rng(0)
        for _ in range(20):  # crosses the 7-step time limit: auto-reset on both
            actions = rng.uniform(-2, 2, size=(5, 1)).astype(np.float32)
            _, ib, idd = _step_alike(batched, dummy, actions)
            for a, b in zip(ib, idd, strict=True):
                assert a.get("TimeLimit.truncated") == b.get("TimeLimit.truncated")
                if "terminal_observation" in b:
                    np.testing.assert_array_equal(
                        a["terminal_observation"], b["terminal_observation"]
                    )
        assert batched.get_attr("spec", indices=[4])[0].id == "Pendulum-v1"
        assert batched.env_is_wrapped(Monitor) == [False] * 5
    finally:
        batched.close()
        dummy.close()


def test_worker_count_is_checked():
    with pytest.raises(ValueError, match=r"n_workers = 3 must be in \[1, n_envs = 2\]"):
        BatchedSubprocVecEnv(_fns(2), n_workers=3)


def test_info_keys_are_filtered_in_the_worker():
    venv = BatchedSubprocVecEnv(_fns(2), n_workers=2, info_keys=("TimeLimit.truncated",))
    try:
        venv.seed(0)
        venv.reset()
        for _ in range(7):  # the 7th step hits the time limit: terminal_observation
            _, _, dones, infos = venv.step(np.zeros((2, 1), dtype=np.float32))
            assert [sorted(info) for info in infos] == [["TimeLimit.truncated"]] * 2
        assert dones.all()
        assert all(info["TimeLimit.truncated"] for info in infos)
    finally:
        venv.close()


@pytest.mark.slow  # exit codes and unlink: also in the close-drain test
def test_workers_release_the_shared_block_and_it_is_unlinked_on_close():
    venv = BatchedSubprocVecEnv(_fns(3), n_workers=2)
    name = venv.shared.shm.name
    venv.seed(0)
    venv.reset()
    venv.step(np.zeros((3, 1), dtype=np.float32))
    venv.close()
    assert [proc.exitcode for proc in venv.processes] == [0, 0]  # no error in a worker's close
    with pytest.raises(FileNotFoundError):
        SharedMemory(name)


def test_dict_observation_spaces_are_refused():
    fns = [functools.partial(_DictObservation, make_env("Pendulum-v1", {})) for _ in range(2)]
    with pytest.raises(ValueError, match=r"needs array observation spaces.*got Dict"):
        BatchedSubprocVecEnv(fns, n_workers=2)


class _DictObservation(gym.ObservationWrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({"state": env.observation_space})

    def observation(self, observation):
        return {"state": observation}


@pytest.mark.slow  # a dead worker named: also in the kill test
def test_a_worker_whose_env_raises_is_named_and_close_releases_the_block():
    fns = [functools.partial(_FailingStep, make_env("Pendulum-v1", {})) for _ in range(3)]
    venv = BatchedSubprocVecEnv(fns, n_workers=2)
    name = venv.shared.shm.name
    venv.reset()
    with pytest.raises(RuntimeError, match=r"worker 0 \(envs 0-1\) exited with code 1"):
        venv.step(np.zeros((3, 1), dtype=np.float32))
    venv.close()  # the dead worker's pipe is broken: close still stops the other one
    assert not any(proc.is_alive() for proc in venv.processes)
    with pytest.raises(FileNotFoundError):
        SharedMemory(name)


def test_an_in_process_blocks_error_is_raised_as_it_is_and_close_stops_the_worker():
    fns = [functools.partial(_FailingStep, make_env("Pendulum-v1", {})) for _ in range(3)]
    venv = BatchedSubprocVecEnv(fns, n_workers=2, in_process=True)
    name = venv.shared.shm.name
    venv.reset()
    with pytest.raises(RuntimeError, match="env step failed"):
        venv.step(np.zeros((3, 1), dtype=np.float32))
    with pytest.raises(RuntimeError, match=r"in-process block \(envs 0-1\) raised"):
        venv.step(np.zeros((3, 1), dtype=np.float32))  # the worker's reply is still unread
    venv.close()  # the worker process got its step too: close drains it and stops it
    assert not any(proc.is_alive() for proc in venv.processes)
    with pytest.raises(FileNotFoundError):
        SharedMemory(name)


class _FailingStep(gym.Wrapper):
    def step(self, action):
        raise RuntimeError("env step failed")


def test_reset_infos_follow_auto_resets_as_in_dummy_vec_env():
    fns = [
        functools.partial(_CountingResets, make_env("Pendulum-v1", {"max_episode_steps": 3 + i}))
        for i in range(3)
    ]
    batched, dummy = BatchedSubprocVecEnv(fns, n_workers=2), DummyVecEnv(fns)
    try:
        batched.reset(), dummy.reset()
        for _ in range(7):  # the three time limits (3, 4, 5 steps) end at different steps
            actions = np.zeros((3, 1), dtype=np.float32)
            batched.step(actions), dummy.step(actions)
            assert batched.reset_infos == dummy.reset_infos
        assert [info["resets"] for info in batched.reset_infos] == [3, 2, 2]
    finally:
        batched.close()
        dummy.close()


class _CountingResets(gym.Wrapper):
    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.resets = 0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.resets += 1
        return obs, {**info, "resets": self.resets}


def test_has_attr_answers_without_killing_a_worker():
    venv = BatchedSubprocVecEnv(_fns(3), n_workers=2)
    try:
        assert venv.has_attr("spec")
        assert not venv.has_attr("no_such_attribute")
        venv.reset()
        venv.step(np.zeros((3, 1), dtype=np.float32))  # both workers still answer
        assert all(proc.is_alive() for proc in venv.processes)
    finally:
        venv.close()


def test_close_drains_a_step_in_flight_and_closes_the_parent_pipes():
    venv = BatchedSubprocVecEnv(_fns(3), n_workers=2)
    name = venv.shared.shm.name
    venv.reset()
    venv.step_async(np.zeros((3, 1), dtype=np.float32))
    venv.close()  # before step_wait: the replies are read, then the workers told to close
    assert all(remote.closed for remote in venv.remotes)
    assert [proc.exitcode for proc in venv.processes] == [0, 0]  # closed, not terminated
    with pytest.raises(FileNotFoundError):
        SharedMemory(name)


def test_every_call_to_a_dead_worker_names_it():
    venv = BatchedSubprocVecEnv(_fns(3), n_workers=2)
    try:
        venv.reset()
        venv.processes[1].kill()
        venv.processes[1].join()
        dead = r"worker 1 \(envs 2-2\) exited with code -9"
        calls = {
            "reset": venv.reset,
            "get_attr": lambda: venv.get_attr("spec"),
            "set_attr": lambda: venv.set_attr("x", 1),
            "env_method": lambda: venv.env_method("render"),
            "has_attr": lambda: venv.has_attr("spec"),
            "env_is_wrapped": lambda: venv.env_is_wrapped(Monitor),
            "step": lambda: venv.step(np.zeros((3, 1), dtype=np.float32)),
        }
        for what, call in calls.items():  # the first finds it dead, the others refuse
            with pytest.raises(RuntimeError, match=dead):
                call()
            assert venv.processes[0].is_alive(), what
    finally:
        venv.close()
    assert not any(proc.is_alive() for proc in venv.processes)


_FIRST_CALLS = {
    "reset": lambda venv: venv.reset(),
    "step": lambda venv: venv.step(np.zeros((3, 1), dtype=np.float32)),
    "get_attr": lambda venv: venv.get_attr("spec"),
    "set_attr": lambda venv: venv.set_attr("x", 1),
    "env_method": lambda venv: venv.env_method("render"),
    "has_attr": lambda venv: venv.has_attr("spec"),
    "env_is_wrapped": lambda venv: venv.env_is_wrapped(Monitor),
    "get_images": lambda venv: venv.get_images(),
}


@pytest.mark.slow  # a vector env per call; the test above covers reset as the first call
@pytest.mark.parametrize("what", sorted(_FIRST_CALLS))
def test_each_call_finds_a_dead_worker_and_names_it(what):
    venv = BatchedSubprocVecEnv(_fns(3), n_workers=2)
    try:
        venv.reset()
        venv.processes[1].kill()
        venv.processes[1].join()
        with pytest.raises(RuntimeError, match=r"worker 1 \(envs 2-2\) exited with code -9"):
            _FIRST_CALLS[what](venv)
    finally:
        venv.close()


def test_a_worker_whose_envs_fail_to_build_is_named_and_the_others_stopped():
    fns = [functools.partial(make_env, "Pendulum-v1", {}) for _ in range(2)]
    fns.append(functools.partial(make_env, "Pendulum-v1", {"no_such_keyword": 1}))
    with pytest.raises(RuntimeError, match=r"worker 1 \(envs 2-2\) exited with code 1"):
        BatchedSubprocVecEnv(fns, n_workers=2)
    assert multiprocessing.active_children() == []  # worker 0 was stopped too


def test_steered_srb_envs_step_through_the_callers_path_as_in_dummy_vec_env():
    # root anchor and a heading schedule: no env joins the compiled block (the steered
    # recipes of docs/steering.md); the block then steps none and every env its own way
    kwargs = {
        "qp_solver": "box",
        "reference_anchor": "root",
        "steer_lead_deg": 20.0,
        "episode_s": 0.5,
        "heading_commands": {"interval_s": 0.2, "max_turn_deg": 90.0},
    }
    fns = [functools.partial(make_env, "SRBTrack-Walk-v0", kwargs) for _ in range(3)]
    batched = BatchedSubprocVecEnv(fns, n_workers=1, in_process=True)
    dummy = DummyVecEnv(fns)
    try:
        for venv in (batched, dummy):
            venv.seed(5)
        np.testing.assert_array_equal(batched.reset(), dummy.reset())
        rng = np.random.default_rng(1)
        dones = 0
        for _ in range(40):  # crosses the 30-step time limit: auto-resets on both
            actions = rng.uniform(-1, 1, size=(3, 10)).astype(np.float32)
            dd, _, _ = _step_alike(batched, dummy, actions)
            dones += int(dd.sum())
        assert dones >= 3
    finally:
        batched.close()
        dummy.close()
