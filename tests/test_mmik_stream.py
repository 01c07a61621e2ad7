"""MMIK one frame at a time (``mmik.stream``) against the batch retarget of the same rollout."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from mmik.deltas import load_deltas
from mmik.resample import resample_rollout
from mmik.retarget import retarget
from mmik.stream import StreamingRetargeter
from srb_env.locations import policies_dir
from srb_env.motion import load_motion
from srb_env.reference import load_reference
from srb_env.sim.simulation import Snapshot
from trainers.policy import Policy
from trainers.rollout import record_rollout


@pytest.fixture(scope="module")
def steered():
    """3 s of the shipped walk_steer turning under a push, its clip and deltas."""
    policy = Policy.load("walk_steer")
    env_id, kwargs = policy.env_for(None, {"pushes": {"force_n": 150, "interval_s": 1.5}})
    recorder, ended = record_rollout(policy, env_id, kwargs, 3.0, seed=3)
    assert ended is None
    motion = load_motion("walk")
    deltas = load_deltas(policies_dir() / "walk_steer" / "deltas.npz")
    return recorder.rollout(), motion, load_reference(motion), deltas


def _states(roll):
    """The rollout's rows as states (the fields a Snapshot and a rollout share)."""
    names = [n for n in Snapshot._fields if hasattr(roll, n) and n != "reference"]
    for t in range(roll.num_steps):
        yield type("Row", (), {n: getattr(roll, n)[t] for n in names})()


def test_streamed_poses_follow_the_batch_retarget(steered):
    roll, motion, ref, deltas = steered
    batch = retarget(roll, motion, ref, deltas)
    stream = StreamingRetargeter(motion, ref, deltas, roll.terrain_config)
    at_rate = resample_rollout(roll, deltas.dt_s)
    poses, converged = zip(*(stream.step(s) for s in _states(at_rate)), strict=True)
    assert all(converged)
    model = motion.character.model
    diff = np.array([pin.difference(model, a, b) for a, b in zip(batch.q, poses, strict=True)])
    # the body follows the same SRB: the root within a few cm, the joints close on
    # average; only swing feet differ (the stream cannot know where a foot lands)
    assert np.abs(diff[:, :3]).max() < 0.08
    assert np.abs(diff[:, 6:]).mean() < 0.1


def test_reset_makes_the_stream_repeat_itself(steered):
    roll, motion, ref, deltas = steered
    stream = StreamingRetargeter(motion, ref, deltas, roll.terrain_config)
    states = list(_states(resample_rollout(roll, deltas.dt_s)))[:20]
    first = [stream.step(s)[0] for s in states]
    stream.reset()
    again = [stream.step(s)[0] for s in states]
    np.testing.assert_array_equal(np.array(first), np.array(again))
