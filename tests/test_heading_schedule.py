"""The random heading-command schedule (srb_env/task/commands.py)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import srb_env  # noqa: F401  (registers the environments)
from srb_env.task.commands import HeadingSchedule


def test_fixed_interval_draws_nothing_for_the_time():
    schedule = HeadingSchedule(interval_s=2.0)
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert schedule.next_step(0, 60.0, rng) == 120
    assert schedule.next_step(120, 60.0, rng) == 240
    assert rng.bit_generator.state == state  # the training stream is as before


def test_random_intervals_lie_in_their_range_and_steps_from_the_command():
    schedule = HeadingSchedule(
        interval_s=2.0, max_turn_deg=90.0, interval_max_s=4.0, relative_to="command"
    )
    rng = np.random.default_rng(3)
    gaps = [schedule.next_step(0, 60.0, rng) for _ in range(500)]
    assert min(gaps) >= 120
    assert max(gaps) <= 240
    assert max(gaps) - min(gaps) > 100  # spread over the range, not one value
    steps = [schedule.draw(5.0, 1.0, rng) - 1.0 for _ in range(500)]
    assert max(abs(s) for s in steps) <= math.radians(90.0)
    # Without a previous command, or relative to the heading, the heading is the base.
    assert abs(schedule.draw(5.0, None, rng) - 5.0) <= math.radians(90.0)
    by_heading = HeadingSchedule(max_turn_deg=10.0)
    assert abs(by_heading.draw(5.0, 1.0, rng) - 5.0) <= math.radians(10.0)


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"interval_s": 2.0, "interval_max_s": 1.0}, "interval_max_s must be >= interval_s"),
        ({"relative_to": "target"}, "relative_to must be 'heading' or 'command'"),
    ],
)
def test_bad_schedules_are_named(config, match):
    with pytest.raises(ValueError, match=match):
        HeadingSchedule.from_config(config)


def test_env_commands_come_at_random_intervals_and_steps():
    env = gym.make(
        "SRBTrack-Walk-v0",
        reference_anchor="root",
        heading_commands={
            "interval_s": 0.2,
            "interval_max_s": 0.4,
            "max_turn_deg": 30.0,
            "relative_to": "command",
        },
    ).unwrapped
    _, info = env.reset(seed=2)
    targets = [info["target_heading_rad"]]
    for _ in range(60):
        info = env.step(np.zeros(10))[4]
        targets.append(info["target_heading_rad"])
    changes = np.flatnonzero(np.diff(targets)) + 1
    gaps = np.diff(np.concatenate([[0], changes]))
    assert len(changes) >= 3
    assert gaps.min() >= 12
    assert gaps.max() <= 24
    assert np.abs(np.diff(targets)).max() <= math.radians(30.0) + 1e-12
