"""A block of envs in one compiled call (srb_env/envs/block_step.py) against the per-env
compiled step (``step_into``): the same trajectories bit for bit, the same infos at
episode ends, the same errors, and the fallbacks named where ``unsupported_reason`` says."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.monitor import Monitor

import srb_env  # noqa: F401  (registers the envs)
from srb_env.envs.block_step import BlockStep
from srb_env.envs.compiled_step import unsupported_reason
from tests.test_compiled_step import (
    CASES,
    PUSHED,
    _assert_same_info,
    _flat,
    batched_and_dummy,
)
from trainers.batched_vec_env import SharedStepBuffers, _WorkerVecEnv
from trainers.envs import TRAINING_INFO_KEYS, make_env

N_ENVS = 4


class _Pair:
    """``N_ENVS`` envs stepped one by one through ``step_into`` and ``N_ENVS`` alike
    stepped as a block, reset with the same seeds."""

    def __init__(self, kwargs: dict, seed: int, kinds: list[dict] | None = None):
        kinds = kinds or [{}] * N_ENVS
        make = functools.partial(gym.make, "SRBTrack-Walk-v0")
        self.single = [make(**{"qp_solver": "box", **kwargs, **k}) for k in kinds]
        self.blocked = [make(**{"qp_solver": "box", **kwargs, **k}) for k in kinds]
        for i, (a, b) in enumerate(zip(self.single, self.blocked, strict=True)):
            np.testing.assert_array_equal(a.reset(seed=seed + i)[0], b.reset(seed=seed + i)[0])
        self.rows = np.zeros((N_ENVS, 31), np.float32)
        self.single_rows = np.zeros((N_ENVS, 31), np.float32)
        self.rewards, self.dones = np.zeros(N_ENVS, np.float32), np.zeros(N_ENVS, bool)
        self.block = BlockStep(self.blocked, self.rows, self.rewards, self.dones)

    def step(self, actions: np.ndarray) -> tuple[list, object]:
        """Both sides stepped: the single envs' (reward, terminated, truncated, info)
        and the block's result."""
        taken = self.block.step(actions)
        single = [
            env.step_into(actions[i], self.single_rows[i]) for i, env in enumerate(self.single)
        ]
        return single, taken

    def assert_same_state(self) -> None:
        self.block.flush()
        self.block.invalidate()
        for a, b in zip(self.single, self.blocked, strict=True):
            _assert_same_info(_flat(a.snapshot()), _flat(b.snapshot()))


@pytest.mark.parametrize("case", sorted(CASES))
def test_block_is_the_per_env_step_bit_for_bit(case):
    pair = _Pair(CASES[case], seed=11)
    rng = np.random.default_rng(4)
    ends = {"terminated": 0, "truncated": 0}
    for step in range(400):
        # wild actions (clipped past +-1) in odd stretches end episodes; zero ones run on
        amplitude = 1.6 if (step // 50) % 2 else 0.0
        actions = (amplitude * rng.uniform(-1, 1, (N_ENVS, 10))).astype(np.float32)
        single, taken = pair.step(actions)
        assert taken.members == list(range(N_ENVS)), pair.block.outside
        np.testing.assert_array_equal(pair.rows, pair.single_rows, err_msg=f"step {step}")
        for i, (reward, terminated, truncated, info) in enumerate(single):
            assert taken.rewards[i] == reward, (step, i)
            assert pair.rewards[i] == np.float32(reward)
            assert pair.dones[i] == (terminated or truncated)
            assert taken.fallbacks[i] == info["qp_fallback"]
            if terminated or truncated:
                assert taken.ended[i][:3] == (reward, terminated, truncated)
                _assert_same_info(taken.ended[i][3], info)
                ends["terminated" if terminated else "truncated"] += 1
                obs, _ = pair.single[i].reset()
                np.testing.assert_array_equal(pair.blocked[i].reset()[0], obs)
                pair.block.invalidate(i)
            else:
                assert i not in taken.ended
        if step % 97 == 0:  # the lazy commit: the simulations read mid-episode
            pair.assert_same_state()
    assert ends["terminated"] >= 2, ends
    assert ends["truncated"] >= 2, ends
    pair.assert_same_state()


def test_full_infos_and_commands_mid_episode():
    pair = _Pair(CASES["heightfield_pushed"], seed=3)
    rng = np.random.default_rng(0)
    for step in range(40):  # the push of 0.5-0.7 s acts at step 40: push_force_n
        if step == 20:  # a heading command on one env, as a vector env's env_method
            pair.block.flush()
            pair.single[1].unwrapped.set_command(0.7), pair.blocked[1].unwrapped.set_command(0.7)
            pair.block.invalidate()
        actions = rng.uniform(-1, 1, (N_ENVS, 10)).astype(np.float32)
        taken = pair.block.step(actions, full_info=True)
        for i, env in enumerate(pair.single):
            *_, info = env.step_into(actions[i], pair.single_rows[i], full_info=True)
            _assert_same_info(taken.ended[i][3], info)
        np.testing.assert_array_equal(pair.rows, pair.single_rows)
    assert any(np.any(info[3]["push_force_n"]) for info in taken.ended.values())


def test_unsupported_envs_stay_outside_named():
    kinds = [{}, {"reference_anchor": "root"}, {"qp_solver": "osqp"}, {}]
    pair = _Pair({"episode_s": 1.0}, seed=0, kinds=kinds)
    taken = pair.block.step(np.zeros((N_ENVS, 10), np.float32))
    assert taken.members == [0, 3]
    for i in (1, 2):
        assert pair.block.outside[i] == unsupported_reason(pair.blocked[i])
    assert pair.rows[[0, 3]].any(axis=1).all()  # written by the block
    assert not pair.rows[[1, 2]].any()  # left to the caller


def test_a_block_of_unsupported_envs_only_leaves_them_to_the_caller():
    # the steered envs (root anchor, heading schedules) all train through the caller's path
    kinds = [{"reference_anchor": "root"}] * N_ENVS
    pair = _Pair({"episode_s": 1.0}, seed=0, kinds=kinds)
    taken = pair.block.step(np.zeros((N_ENVS, 10), np.float32))
    assert taken.members == []
    assert sorted(pair.block.outside) == list(range(N_ENVS))
    assert not pair.rows.any()


def test_played_gains_leave_the_block_until_the_reset():
    pair = _Pair({}, seed=0)
    zeros = np.zeros((N_ENVS, 10), np.float32)
    pair.step(zeros)
    pair.block.flush()
    pair.blocked[2].unwrapped.set_gains(200.0, 20.0)
    pair.block.invalidate()
    assert pair.block.step(zeros).members == [0, 1, 3]
    assert "set_gains" in pair.block.outside[2]
    pair.blocked[2].reset(seed=0)
    pair.block.invalidate(2)
    assert pair.block.step(zeros).members == [0, 1, 2, 3]


def test_a_bad_action_is_refused_as_the_loop_of_steps_refuses_it():
    pair = _Pair(PUSHED, seed=0)
    zeros = np.zeros((N_ENVS, 10), np.float32)
    for _ in range(30):  # a push is due at step 30 (0.5 s): refused before it is drawn
        pair.step(zeros)
    bad = zeros.copy()
    bad[2, 6] = np.nan
    with pytest.raises(ValueError, match=r"linear_velocity_offset_z\[6\]=nan"):
        pair.block.step(bad)
    steps = [env.unwrapped.snapshot().steps for env in pair.blocked]
    assert steps == [31, 31, 30, 30]  # the envs before it stepped, it and the ones after not
    for i in (0, 1):
        pair.single[i].step_into(zeros[i], pair.single_rows[i])
    pair.assert_same_state()  # the refused env as it was, the others committed
    for _ in range(5):  # the block goes on (env 2 draws its push now)
        _, taken = pair.step(zeros)
    assert taken.members == [0, 1, 2, 3]
    pair.assert_same_state()
    assert np.any(pair.blocked[2].unwrapped.snapshot().push_force_n)


def test_a_worker_steps_its_monitored_box_envs_as_one_block():
    make = functools.partial(make_env, "SRBTrack-Walk-v0", {"qp_solver": "box"})
    worker = _WorkerVecEnv([lambda: Monitor(make()) for _ in range(3)], TRAINING_INFO_KEYS)
    shared = SharedStepBuffers(3, worker.observation_space, worker.action_space)
    try:
        worker.attach(shared.shm.name, 3, slice(0, 3))
        worker.seed(0)
        worker.reset()
        infos, _ = worker.step_shared()
        assert worker.block.outside == {}
        assert [info.keys() for info in infos] == [{"TimeLimit.truncated", "qp_fallback"}] * 3
        assert [env.total_steps for env in worker.envs] == [1, 1, 1]
    finally:
        worker.close()
        shared.close()


def test_commands_reach_the_block_envs_of_a_batched_vec_env_committed():
    batched, dummy = batched_and_dummy(seed=9)
    try:
        np.testing.assert_array_equal(batched.reset(), dummy.reset())
        rng = np.random.default_rng(3)
        for step in range(70):  # 60-step episodes: auto-resets after the commands too
            if step == 25:  # mid-episode: read the simulations, then command a heading
                for vec in (batched, dummy):
                    vec.env_method("set_command", 0.6, indices=[1, 2])
                a, b = (vec.env_method("snapshot") for vec in (batched, dummy))
                for x, y in zip(a, b, strict=True):
                    _assert_same_info(_flat(x), _flat(y))
            actions = rng.uniform(-1, 1, (4, 10)).astype(np.float32)
            ob, rb, db, _ = batched.step(actions)
            od, rd, dd, _ = dummy.step(actions)
            np.testing.assert_array_equal(ob, od, err_msg=f"step {step}")
            np.testing.assert_array_equal(rb, rd)
            np.testing.assert_array_equal(db, dd)
    finally:
        batched.close()
        dummy.close()
