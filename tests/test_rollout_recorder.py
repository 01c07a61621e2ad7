"""RolloutRecorder: what it saves is what the env did."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import srb_env  # noqa: F401
from srb_env.rollout_file import load_rollout
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from srb_env.wrappers import RolloutRecorder


def test_records_the_episode_and_round_trips(tmp_path):
    env = RolloutRecorder(gym.make("SRBTrack-Walk-v0"), policy="zero")
    env.reset(seed=3)
    coms, forces = [], []
    for _ in range(20):
        _, _, terminated, truncated, info = env.step(np.zeros(10, dtype=np.float32))
        coms.append(env.unwrapped.snapshot().com_pos_m)
        forces.append(info["contact_forces_n"].copy())
        assert not terminated
        assert not truncated
    rollout = load_rollout(env.save(tmp_path / "walk.npz"))
    assert rollout.num_steps == 20
    np.testing.assert_array_equal(rollout.com_pos_m, np.array(coms))
    np.testing.assert_array_equal(rollout.contact_force_n.reshape(20, -1, 3), np.array(forces))
    np.testing.assert_allclose(np.diff(rollout.time_s), 1 / 60)
    assert rollout.meta["motion"]["reference_key"] == env.unwrapped.ref.key
    assert rollout.terrain_config["kind"] == "flat"
    assert rollout.meta["policy"] == "zero"
    # The recorded config rebuilds the env, and the tracking target is the env's own.
    assert rollout.env_config == env.unwrapped.config()
    np.testing.assert_array_equal(
        rollout.tracking_com_pos_m[-1], env.unwrapped.snapshot().tracking_com_pos_m
    )
    # Stance feet carry the load: the recorded forces hold the body up on average.
    mean_vertical = rollout.contact_force_n[..., 2].sum(axis=(1, 2)).mean()
    assert mean_vertical == pytest.approx(env.unwrapped.ref.mass_kg * STANDARD_GRAVITY, rel=0.3)
    env.reset(seed=3)
    with pytest.raises(RuntimeError, match="no steps recorded"):
        env.rollout()
