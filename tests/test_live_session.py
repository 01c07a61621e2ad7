"""srb-live without a browser: the session's requests and checks, and real-time pacing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from srb_live.pacing import Pacer
from srb_live.session import MAX_PUSH_N, LiveInputError, LiveSession, live_controllers


class FakeClock:
    """A wall clock that moves only when told (and when the pacer sleeps)."""

    def __init__(self):
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s

    def sleep(self, seconds: float) -> None:
        self.now_s += seconds


def run_steps(pacer: Pacer, clock: FakeClock, steps: int, work_s: float) -> None:
    for _ in range(steps):
        clock.now_s += work_s  # the step's own compute time
        pacer.wait(1.0)


def test_pacer_keeps_real_time_when_steps_are_quick():
    clock = FakeClock()
    pacer = Pacer(1 / 60, clock, clock.sleep)
    run_steps(pacer, clock, 120, work_s=0.002)
    assert pacer.realtime_factor() == pytest.approx(1.0, rel=1e-6)
    assert not pacer.behind(1.0)
    assert pacer.late_steps == 0


def test_pacer_slows_down_and_says_so_but_runs_every_step():
    clock = FakeClock()
    pacer = Pacer(1 / 60, clock, clock.sleep)
    run_steps(pacer, clock, 120, work_s=0.030)  # each step needs 30 ms of a 16.7 ms budget
    assert pacer.late_steps >= 119  # each ran late (the first had a step of slack), none waited
    assert pacer.realtime_factor() == pytest.approx((1 / 60) / 0.030, rel=1e-6)
    assert pacer.behind(1.0)
    run_steps(pacer, clock, 120, work_s=0.002)  # quick again: back to real time
    assert pacer.realtime_factor() == pytest.approx(1.0, rel=1e-6)


@pytest.fixture(scope="module")
def session():
    return LiveSession("walk_steer", "flat")


def test_live_controllers_start_with_the_four_named_ones():
    assert live_controllers()[:4] == ["walk_steer", "walk", "run", "jump"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        ((MAX_PUSH_N + 1, 0.2, 0.0, (0, 0, 0)), "push force"),
        ((100.0, 0.0, 0.0, (0, 0, 0)), "push duration"),
        ((100.0, 0.2, float("inf"), (0, 0, 0)), "push direction"),
        ((100.0, 0.2, 0.0, (0, 0, 2.0)), "push point"),
        ((100.0, 0.2, 0.0, "abc"), "push point"),
        (("100", 0.2, 0.0, (0, 0, 0)), "push force"),
    ],
)
def test_bad_pushes_are_refused_with_the_value_named(session, args, words):
    with pytest.raises(LiveInputError, match=words):
        session.push(*args)


def test_bad_names_are_refused_and_the_session_keeps_its_controller(session):
    with pytest.raises(LiveInputError, match="choose one of"):
        session.switch("nope")
    with pytest.raises(LiveInputError, match="terrain 'lava'"):
        session.set_terrain("lava")
    with pytest.raises(LiveInputError, match="heading"):
        session.set_heading(float("nan"))
    assert session.controller.name == "walk_steer"
    assert session.terrain_name == "flat"
    session.step()


def test_a_push_acts_on_the_next_step(session):
    session.step()
    session.push(300.0, 0.1, 90.0, (0.0, 0.0, 0.1))
    report = session.step()
    np.testing.assert_allclose(report.snapshot.push_force_n, [0.0, 300.0, 0.0], atol=1e-9)


def test_hard_switch_and_terrain_restart_the_clip_and_the_command_steers_only_steerable(
    session,
):
    session.set_blend(0.0)  # a hard switch (blended ones: tests/test_live_blend.py)
    session.set_heading(90.0)
    assert session.controller.base.task.target_heading_rad(
        session.controller.base.simulation
    ) == pytest.approx(math.pi / 2)
    session.switch("walk")
    assert session.controller.base.motion.name == "walk"
    assert not session.controller.steerable
    session.switch("jump")
    session.set_terrain("stairs")
    snap = session.snapshot()
    assert session.controller.base.motion.name == "jump"
    assert session.controller.base.terrain.kind == "stairs"
    assert snap.steps == 0
    report = session.step()
    assert report.snapshot.steps == 1
    q = session.full_body(report.snapshot)
    assert q.shape == (session.controller.base.motion.character.model.nq,)
    assert np.isfinite(q).all()
    session.switch("walk_steer")
    assert session.controller.base.terrain.kind == "stairs"


def test_a_box_goes_ahead_of_the_character_and_stays_with_the_controller(session):
    with pytest.raises(LiveInputError, match="box mass 7"):
        session.set_box(7.0)
    session.set_box(10.0)
    snap = session.snapshot()
    assert snap.box_center_m.shape == (1, 3)
    assert snap.steps == 0
    ahead = snap.box_center_m[0, :2] - snap.com_pos_m[:2]
    assert np.linalg.norm(ahead) > 1.0
    for _ in range(5):
        session.step()
    session.switch("walk")  # the world goes with every controller
    assert session.snapshot().box_center_m.shape == (1, 3)
    session.set_box(None)
    assert session.snapshot().box_center_m.shape == (0, 3)
