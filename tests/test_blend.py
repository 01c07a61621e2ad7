"""Transitions between controllers: the blend's maths, the env's public hooks, plans."""

from __future__ import annotations

import numpy as np
import pytest

from srb_env.motion import load_motion
from srb_env.reference import load_reference, sample_reference
from srb_env.reference.blend import (
    Placement,
    Transition,
    blend_samples,
    blended_counter,
    counter_contact,
    event_matched_start_s,
    gait_counter,
    place_reference,
    time_to_lift_off_s,
    transition_reference,
)
from srb_env.spatial import yaw_of


@pytest.fixture(scope="module")
def walk():
    return load_reference(load_motion("walk"))


@pytest.fixture(scope="module")
def run():
    return load_reference(load_motion("run"))


def test_the_shared_phase_advances_at_the_blended_rate():
    timing = Transition(1.2, 0.8, 0.3, 0.2, 0.5)  # both a quarter into their cycles
    u = np.linspace(-0.2, 1.0, 1201)
    w, cycles = timing.weight(u), timing.cycles(u)
    assert w[u <= 0].max() == 0.0
    assert w[u >= 0.5].min() == 1.0
    rate = np.gradient(cycles, u)
    expected = (1 - w) / 1.2 + w / 0.8
    np.testing.assert_allclose(rate[1:-1], expected[1:-1], atol=1e-3)
    time_a, time_b = timing.clip_times_s(u)
    np.testing.assert_allclose(time_a / 1.2 - 0.25, time_b / 0.8 - 0.25)  # phase-aligned


def test_weights_0_and_1_give_each_reference_exactly(walk, run):
    a = sample_reference(walk, np.linspace(0, 2, 50))
    b = sample_reference(run, np.linspace(0, 2, 50))
    for weight, side in ((0.0, a), (1.0, b)):
        out = blend_samples(a, b, np.full(50, weight))
        for name, value in out.items():
            np.testing.assert_array_equal(value, getattr(side, name), err_msg=name)
    half = blend_samples(a, b, np.full(50, 0.5))
    np.testing.assert_allclose(half["com_pos_m"], 0.5 * (a.com_pos_m + b.com_pos_m))
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", half["rot"], half["rot"])[0], np.eye(3), atol=1e-12
    )


@pytest.mark.parametrize("clip", ["walk", "run", "jump"])
def test_the_gait_counter_agrees_with_the_clips_contacts(clip):
    ref = load_reference(load_motion(clip))
    times = ref.times_s[:-1] + 1e-9  # on the frames (a loop's last repeats the first)
    counter = gait_counter(ref, times)
    np.testing.assert_array_equal(counter_contact(counter), ref.contact[:-1])
    # it rises monotonically, by 2 per cycle and foot (one stance, one swing)
    later = gait_counter(ref, np.linspace(0, 3 * ref.duration_s, 2000))
    assert (np.diff(later, axis=0) >= 0).all()
    np.testing.assert_allclose(
        gait_counter(ref, times + ref.duration_s) - counter, 2 * len(ref.intervals()[0])
    )


def _runs_s(flags: np.ndarray, value: bool, dt_s: float) -> np.ndarray:
    """Lengths (s) of the runs of ``value`` in one foot's flags that start and end inside."""
    edges = np.flatnonzero(np.diff(flags.astype(int)))
    starts, stops = edges[:-1], edges[1:]
    return (stops - starts)[flags[starts + 1] == value] * dt_s


@pytest.mark.parametrize("order", ["walk->run", "run->walk"])
def test_blended_stances_and_swings_stay_within_the_clips_own(walk, run, order):
    # the event-paired counters give no stance, swing, double stance or flight much
    # longer than the longer of the two clips' own, at any starting phase (the signed
    # times to each clip's nearest event gave stances of 1.3 s against the walk's 0.8 s
    # and double stances of 0.7 s against its 0.17 s); a swing can stretch a little
    # while B's counter, behind A's, gains weight
    a, b = (walk, run) if order == "walk->run" else (run, walk)
    dt = 1 / 240

    def longest(flags):
        both, none = flags.all(axis=1), ~flags.any(axis=1)
        out = [_runs_s(flags[:, j], v, dt) for j in range(flags.shape[1]) for v in (True, False)]
        out += [_runs_s(both, True, dt), _runs_s(none, True, dt)]
        return np.array([x.max(initial=0.0) for x in out])

    own = np.maximum(
        longest(sample_reference(walk, np.arange(0, 4, dt)).contact),
        longest(sample_reference(run, np.arange(0, 4, dt)).contact),
    )
    for phase in np.linspace(0, 1, 20, endpoint=False):
        start_a = (2 + phase) * a.duration_s
        start_a, start_b = event_matched_start_s(a, b, start_a)
        timing = Transition(a.duration_s, b.duration_s, start_a, start_b, 1.0)
        clip = transition_reference(a, b, timing, frame_s=dt)
        assert (longest(clip.contact) <= 1.15 * own + 2 * dt).all(), phase


def test_contact_changes_exactly_where_the_blended_counter_crosses_an_integer(walk, run):
    u = np.arange(0, 1.5, 1 / 240)
    weight = np.clip(u / 1.0, 0, 1)
    counter_a, counter_b = gait_counter(walk, 0.4 + u), gait_counter(run, 0.1 + u)
    counter = blended_counter(counter_a, counter_b, weight)
    assert (np.abs(counter[0] - counter_a[0]) < 1e-12).all()
    assert (np.diff(counter, axis=0) >= 0).all()
    flags = counter_contact(counter)
    changed = flags[1:] != flags[:-1]
    crossed = np.floor(counter[1:]) != np.floor(counter[:-1])
    assert changed.any()
    np.testing.assert_array_equal(changed, crossed)
    # with A alone (weight 0) the rule gives A's own contacts, with B alone B's
    alone = counter_contact(blended_counter(counter_a, counter_b, np.zeros_like(u)))
    np.testing.assert_array_equal(alone, sample_reference(walk, 0.4 + u + 1e-9).contact)
    ended = counter_contact(blended_counter(counter_a, counter_b, np.r_[0.0, np.ones(len(u) - 1)]))
    np.testing.assert_array_equal(ended[1:], sample_reference(run, 0.1 + u[1:] + 1e-9).contact)


def test_placement_puts_b_on_a(walk, run):
    start_b = 0.3
    placed = place_reference(run, Placement.aligning(walk, 0.5, run, start_b))
    a, b = sample_reference(walk, 0.5), sample_reference(placed, start_b)
    np.testing.assert_allclose(b.com_pos_m[0, :2], a.com_pos_m[0, :2], atol=1e-12)
    assert yaw_of(b.rot[0]) == pytest.approx(yaw_of(a.rot[0]), abs=1e-12)
    assert b.com_pos_m[0, 2] == pytest.approx(sample_reference(run, start_b).com_pos_m[0, 2])


def test_transition_clip_starts_as_a_and_ends_as_b(walk, run):
    start_b = 0.3
    placed = place_reference(run, Placement.aligning(walk, 0.5, run, start_b))
    timing = Transition(walk.duration_s, run.duration_s, 0.5, start_b, 0.5)
    clip = transition_reference(walk, placed, timing, lead_s=0.1)
    before, after = 0.05, 0.1 + 0.5 + 0.3  # u = -0.05 and u = 0.8
    a = sample_reference(walk, timing.clip_times_s(before - 0.1)[0])
    b = sample_reference(placed, timing.clip_times_s(after - 0.1)[1])
    for got, want in ((sample_reference(clip, before), a), (sample_reference(clip, after), b)):
        np.testing.assert_allclose(got.com_pos_m, want.com_pos_m, atol=2e-3)
        np.testing.assert_allclose(got.rot, want.rot, atol=2e-3)
    assert not clip.loop
    assert clip.name == "walk->run"


# ---------------------------------------------------------------- the env and the controller

BODY = {"pushes": None, "heading_commands": None, "phase_params": {"signed_stride": True}}


def _arrays(recorder) -> dict[str, np.ndarray]:
    rollout = recorder.rollout()
    return {
        name: getattr(rollout, name)
        for name in ("com_pos_m", "rot", "lin_vel_mps", "contact", "foot_pos_m", "reference_time_s")
    }


def _plain(name: str, seconds: float, seed: int):
    from trainers.policy import Policy
    from trainers.rollout import record_rollout

    policy = Policy.load(name)
    env_id, kwargs = policy.env_for(None, BODY)
    recorder, _ = record_rollout(policy, env_id, kwargs, seconds, seed)
    return _arrays(recorder)


def _planned(plan, seed: int):
    from trainers.rollout import record_plan

    recorder, fell, _, _ = record_plan(plan, plan[0].controller, BODY, seed)
    return recorder, fell


@pytest.mark.parametrize("name", ["walk_push", "run"])
def test_a_controller_at_weight_0_or_1_is_the_plain_policy_bit_for_bit(name):
    from trainers.rollout import PlanSegment

    plain = _plain(name, 1.5, 3)
    recorder, _ = _planned([PlanSegment(None, 1.5, name)], 3)
    for key, value in _arrays(recorder).items():
        np.testing.assert_array_equal(value, plain[key], err_msg=key)
    rollout = recorder.rollout()
    assert (rollout.blend_weight == 0).all()
    assert (rollout.controller == 0).all()


def test_until_a_blend_starts_the_run_is_a_alone_and_then_b_takes_over():
    from trainers.rollout import PlanSegment

    plain = _plain("walk_push", 3.5, 5)
    recorder, fell = _planned(
        [PlanSegment(None, 1.0, "walk_push"), PlanSegment(None, 2.5, "run", 0.5)], 5
    )
    rollout = recorder.rollout()
    assert fell is None
    blending = (rollout.controller == [0, 1]).all(axis=1)
    # the blend waits for the walk's next touch-down, at most a cycle after its segment
    start = int(np.flatnonzero(blending)[0])
    assert 60 <= start <= 60 + 1.27 * 60 + 1
    landed = rollout.contact[start - 2 : start + 1]
    assert (landed[-1] & ~landed[0]).any()
    for key, value in _arrays(recorder).items():  # walk_push alone until then, bit for bit
        np.testing.assert_array_equal(value[:start], plain[key][:start], err_msg=key)
    weight = rollout.blend_weight[blending]
    assert (np.diff(weight) > 0).all()
    assert weight[-1] > 0.9
    assert (rollout.controller[-1] == [1, 1]).all()  # B alone at the end
    assert [c["policy"] for c in rollout.meta["controllers"]] == ["walk_push", "run"]
    # each clip's time follows the shared phase: their phases keep one offset
    times = rollout.clip_time_s[blending]
    offset = times[:, 0] / 1.266616 - times[:, 1] / 0.799968
    np.testing.assert_allclose(np.sin(2 * np.pi * offset), np.sin(2 * np.pi * offset[0]), atol=1e-3)
    np.testing.assert_allclose(np.cos(2 * np.pi * offset), np.cos(2 * np.pi * offset[0]), atol=1e-3)


def test_lift_off_times_agree_with_the_clips_contacts(walk, run):
    times = np.arange(0, 2 * run.duration_s, 1 / 240)
    left = time_to_lift_off_s(run, times)
    flight = ~sample_reference(run, times + 1e-9).contact.any(axis=1)
    assert np.isinf(left[flight]).all()
    assert np.isfinite(left[~flight]).all()
    # at a touch-down, a whole stance (the run's 0.17 s) lies ahead
    start = run.intervals()[0][0]
    assert time_to_lift_off_s(run, start[0] + 1e-9)[0] == pytest.approx(start[1] - start[0])
    # it counts down at the clip's pace
    np.testing.assert_allclose(np.diff(time_to_lift_off_s(walk, [0.1, 0.2])), -0.1, atol=1e-9)


@pytest.mark.parametrize(
    ("a_name", "b_name"), [("walk", "jump"), ("jump", "walk"), ("walk", "run"), ("run", "walk")]
)
def test_transitions_start_at_a_touch_down_matched_in_b(a_name, b_name):
    a, b = (load_reference(load_motion(n)) for n in (a_name, b_name))
    dt = 1 / 240
    for phase in np.linspace(0, 1, 8, endpoint=False):
        asked = (3 + phase) * a.duration_s
        start_a, start_b = event_matched_start_s(a, b, asked)
        assert asked <= start_a <= asked + a.duration_s + dt
        assert 0 <= start_b < b.duration_s
        # A: a foot has just touched down (feet landing together: all of them)
        before = sample_reference(a, start_a - 0.06).contact[0]
        now = sample_reference(a, start_a + 1e-9).contact[0]
        assert (now & ~before).any()
        # B: the same feet in stance where it can (the run never has both), and its
        # next lift-off as far ahead as A's
        b_now = sample_reference(b, start_b + 1e-9).contact[0]
        gap = abs(time_to_lift_off_s(b, start_b)[0] - time_to_lift_off_s(a, start_a)[0])
        if "run" in (a_name, b_name):
            assert (b_now & now).any()  # the foot that landed is down in B too
        else:
            np.testing.assert_array_equal(b_now, now)
        # (a jump's landing has 1.3 s of stance ahead, a walk at most 0.8 s)
        assert gap <= 0.01 or a_name == "jump"
    if (a_name, b_name) == ("walk", "jump"):  # into the crouch 0.16 s before take-off
        assert time_to_lift_off_s(b, start_b)[0] == pytest.approx(0.167, abs=0.01)


@pytest.mark.parametrize("qp_solver", ["osqp", "box"])
def test_the_simulation_plays_the_blended_contacts_and_a_reset_restores_its_clip(
    walk, run, qp_solver
):
    import gymnasium as gym

    import srb_env  # noqa: F401

    env = gym.make(
        "SRBTrack-Walk-v0",
        qp_solver=qp_solver,
        reference_anchor="body",
        phase_params={"beta": 0.0, "late_scale": 1.0, "early_scale": 1.0},
    )
    env.reset(seed=1)
    reference = [env.unwrapped.snapshot().com_pos_m]
    for _ in range(20):
        env.step(np.zeros(10, dtype=np.float32))
        reference.append(env.unwrapped.snapshot().com_pos_m)
    env.reset(seed=1)
    sim = env.unwrapped.simulation
    tau = sim.reference_time_s
    _, start_b = event_matched_start_s(walk, run, tau)
    placed = place_reference(run, Placement.aligning(env.unwrapped.ref, tau, run, start_b))
    timing = Transition(walk.duration_s, run.duration_s, tau, start_b, 0.3)
    clip = transition_reference(env.unwrapped.ref, placed, timing)
    env.unwrapped.play_reference(clip, 0.1)
    env.unwrapped.set_gains(200.0, 20.0)
    dt = sim.config.dt_s
    for _ in range(40):
        before = sim.reference_time_s
        env.step(np.zeros(10, dtype=np.float32))
        last_substep = sample_reference(clip, before + dt + 1e-9).contact[0]
        np.testing.assert_array_equal(sim.feet.stance, last_substep)
    assert sim.clock.ref is clip
    env.reset(seed=1)  # the configured clip and gains again: the same trajectory as before
    again = [env.unwrapped.snapshot().com_pos_m]
    for _ in range(20):
        env.step(np.zeros(10, dtype=np.float32))
        again.append(env.unwrapped.snapshot().com_pos_m)
    np.testing.assert_array_equal(np.array(again), np.array(reference))
    with pytest.raises(ValueError, match="kp must be finite and >= 0"):
        env.unwrapped.set_gains(-1.0, 1.0)
    with pytest.raises(ValueError, match="reference_time_s must be finite"):
        env.unwrapped.play_reference(clip, float("nan"))


def test_bad_plans_and_mismatched_controllers_are_named(tmp_path):
    from trainers.blended_policy import Controller, check_shared_settings
    from trainers.rollout import load_plan, plan_controllers

    head = '[[segment]]\nduration_s = 1\ncontroller = "walk_push"\n'
    for text, match in [
        (
            head + '[[segment]]\nduration_s = 1\ncontroller = "run"\nblend_s = -0.5\n',
            "blend_s must be >= 0",
        ),
        (
            head + '[[segment]]\nduration_s = 1\ncontroller = "run"\nblend_s = 2\n',
            "longer than its duration_s",
        ),
        (head + "[[segment]]\nduration_s = 1\nblend_s = 0.5\n", "changes no controller"),
        (
            head + "[[segment]]\nduration_s = 1\ncontroller = 3\n",
            "controller must be a policy name",
        ),
        ("[[segment]]\nduration_s = 1\nspeed = 2\n", "needs duration_s and may have"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ValueError, match=match):
            load_plan(bad)
    good = tmp_path / "plan.toml"
    good.write_text(head + '[[segment]]\nduration_s = 1\ncontroller = "runn"\n')
    with pytest.raises(ValueError, match=r"unknown controller 'runn'.*shipped policies"):
        plan_controllers(load_plan(good), "walk_push", {})
    plan = load_plan(tmp_path / "plan.toml")
    assert plan[1].blend_s == 0.5  # the default blend
    with pytest.raises(ValueError, match=r"reference_anchor: walk_steer 'root', run 'body'"):
        check_shared_settings([Controller.load("walk_steer"), Controller.load("run")], set())
    check_shared_settings(
        [Controller.load("walk_steer"), Controller.load("run")],
        {"reference_anchor"},
    )


def test_a_plan_runs_each_controller_with_its_own_steering_and_clock_unless_given_for_all():
    from trainers.blended_policy import Controller, run_together

    walk_steer, run_steer = Controller.load("walk_steer"), Controller.load("run_steer")
    own = run_together([walk_steer, run_steer], {})
    # walk_steer's run-time lead, ungated; run_steer's as trained
    assert [c.steering for c in own] == [(30.0, False), (20.0, False)]
    walk_push, run = Controller.load("walk_push"), Controller.load("run")
    eq5, signed = walk_push.phase_params, run.phase_params
    assert not eq5.signed_stride  # eq. 5
    assert eq5.early_scale == 2.0  # the timing rules on
    assert signed.signed_stride  # the run's re-ship
    assert signed.early_scale == 1.0  # the timing rules off
    assert [c.phase_params for c in run_together([walk_push, run], {})] == [eq5, signed]
    given = run_together([walk_push, run], {"phase_params": {"signed_stride": True}})
    assert [c.phase_params.signed_stride for c in given] == [True, True]
    assert given[0].phase_params.early_scale == 2.0  # the given dict over the defaults
    with pytest.raises(ValueError, match=r"phase_params\.beta must be finite and >= 0"):
        run_together([walk_push], {"phase_params": {"beta": -1.0}})
    given = run_together([walk_steer, run_steer], {"steer_lead_deg": 25.0})
    assert [c.steering for c in given] == [(25.0, False), (25.0, False)]
    both = run_together([walk_steer, run_steer], {"steer_inside_stance": True})
    assert [c.steering for c in both] == [(30.0, True), (20.0, True)]
    with pytest.raises(ValueError, match="steer_lead_deg must be finite and >= 0, got -1"):
        run_together([walk_steer], {"steer_lead_deg": -1.0})
    with pytest.raises(ValueError, match=r"reference_anchor: walk_steer 'root', run 'body'"):
        run_together([walk_steer, Controller.load("run")], {"steer_lead_deg": 20.0})
    # the capture-point landing gain: each its own (walk_env 1.0, run_env 0.5), or given
    envs = [Controller.load("walk_env"), Controller.load("run_env")]
    assert [c.capture_gain for c in run_together(envs, {})] == [1.0, 0.5]
    assert [c.capture_gain for c in run_together(envs, {"capture_gain": 0.0})] == [0.0, 0.0]
    with pytest.raises(ValueError, match="capture_gain must be finite and >= 0, got -1"):
        run_together(envs, {"capture_gain": -1.0})
    # the take-off yaw gain likewise
    assert [c.takeoff_yaw_gain for c in run_together(envs, {"takeoff_yaw_gain": 1.5})] == [1.5] * 2
    with pytest.raises(ValueError, match="takeoff_yaw_gain must be finite and >= 0, got -1"):
        run_together(envs, {"takeoff_yaw_gain": -1.0})
    # the path pull and the contact QP's limits: each its own, or given
    own = [(c.path_pull_m, c.max_normal_force_n, c.qp_yaw_weight) for c in run_together(envs, {})]
    assert own == [(0.5, 850.0, 0.2), (0.0, None, 1.0)]
    given = run_together(envs, {"max_normal_force_n": None, "path_pull_m": 0.0})
    assert [(c.path_pull_m, c.max_normal_force_n) for c in given] == [(0.0, None)] * 2


def test_mmik_blends_the_two_clips_with_the_srb_weight():
    import dataclasses

    from mmik.deltas import load_deltas
    from mmik.fullbody_reference import FullBodyReference
    from mmik.resample import resample_rollout
    from mmik.targets import ClipTargets, rollout_targets
    from srb_env.locations import policies_dir
    from trainers.rollout import PlanSegment

    recorder, fell = _planned(
        [PlanSegment(None, 1.0, "walk_push"), PlanSegment(None, 1.5, "run", 0.5)], 5
    )
    assert fell is None
    clips = []
    for name, clip in (("walk_push", "walk"), ("run", "run")):
        motion = load_motion(clip)
        ref = load_reference(motion)
        deltas = load_deltas(policies_dir() / name / "deltas.npz")
        clips.append(ClipTargets(FullBodyReference(motion, ref), ref, deltas))
    roll = resample_rollout(recorder.rollout(), clips[0].deltas.dt_s)
    character = load_motion("walk").character
    blended = rollout_targets(roll, character, clips)
    alone_a = rollout_targets(
        dataclasses.replace(roll, blend_weight=np.zeros(roll.num_steps)), character, clips
    )
    b_only = np.ones(roll.num_steps)
    alone_b = rollout_targets(dataclasses.replace(roll, blend_weight=b_only), character, clips)
    weight = roll.blend_weight
    a_rows = weight == 0
    np.testing.assert_array_equal(blended.pose[a_rows], alone_a.pose[a_rows])
    mid = (weight > 0.2) & (weight < 0.8)
    assert mid.any()
    # a blended pose lies between A's and B's: closer to each than they are to each other
    gap = np.linalg.norm(alone_a.pose[mid, 7:] - alone_b.pose[mid, 7:], axis=1)
    to_a = np.linalg.norm(blended.pose[mid, 7:] - alone_a.pose[mid, 7:], axis=1)
    to_b = np.linalg.norm(blended.pose[mid, 7:] - alone_b.pose[mid, 7:], axis=1)
    assert (to_a < gap + 1e-9).all()
    assert (to_b < gap + 1e-9).all()
    assert np.isfinite(blended.centroidal_vel).all()


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 4])
def test_shipped_walk_run_walk_plan_stands_and_retargets(seed):
    from pathlib import Path

    from mmik.deltas import load_deltas
    from mmik.retarget import retarget
    from srb_env.locations import policies_dir
    from trainers.rollout import load_plan

    plan = load_plan(Path(__file__).parents[1] / "scripts" / "plans" / "walk_run_walk.toml")
    recorder, fell = _planned(plan, seed)
    rollout = recorder.rollout()
    assert fell is None
    assert rollout.time_s[-1] == pytest.approx(11.0, abs=0.02)
    assert rollout.controller[0].tolist() == [0, 0]
    assert rollout.controller[-1].tolist() == [0, 0]
    assert ((rollout.controller == [1, 1]).all(axis=1)).any()  # the run alone in between
    clips = [
        (
            load_motion(clip),
            load_reference(load_motion(clip)),
            load_deltas(policies_dir() / name / "deltas.npz"),
        )
        for name, clip in (("walk_push", "walk"), ("run", "run"))
    ]
    result = retarget(rollout, *clips[0], more_clips=(clips[1],))
    assert np.isfinite(result.q).all()
    assert result.converged.mean() > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 4, 7])
def test_walk_run_walk_stands_where_the_nearest_event_contacts_fell(seed):
    # seeds 1, 4 and 7 of benchmarks/transitions.py fell in the run -> walk blend with
    # the signed seconds to each clip's nearest event (a 0.6-0.7 s double stance at
    # 3.9 m/s); with the event-paired counters they stand, and the double stances stay
    # near the walk's own (0.17 s of its clip; the phase clock plays it at 0.85-2x)
    from benchmarks.transitions import episode_plan

    recorder, fell = _planned(episode_plan("walk_push", "run", seed, 4.0, 1.0), seed)
    assert fell is None
    rollout = recorder.rollout()
    both = rollout.contact.all(axis=1)
    assert _runs_s(both, True, rollout.meta["dt_s"]).max(initial=0.0) <= 0.25


@pytest.fixture(scope="module")
def switched():
    """walk_push switched to jump (a blend of 0 s), at 30 fps, with both clips' targets."""
    from mmik.deltas import load_deltas
    from mmik.fullbody_reference import FullBodyReference
    from mmik.resample import resample_rollout
    from mmik.targets import ClipTargets
    from srb_env.locations import policies_dir
    from trainers.rollout import PlanSegment

    recorder, fell = _planned(
        [PlanSegment(None, 1.0, "walk_push"), PlanSegment(None, 1.2, "jump", 0.0)], 3
    )
    assert fell is None
    clips, triples = [], []
    for name in ("walk_push", "jump"):
        motion = load_motion("walk" if name == "walk_push" else name)
        ref = load_reference(motion)
        deltas = load_deltas(policies_dir() / name / "deltas.npz")
        clips.append(ClipTargets(FullBodyReference(motion, ref), ref, deltas))
        triples.append((motion, ref, deltas))
    return recorder.rollout(), resample_rollout(recorder.rollout(), 1 / 30), clips, triples


def _pose_steps(model, poses: np.ndarray) -> np.ndarray:
    """(N - 1,) size of each frame's change of the joints (rad, tangent norm)."""
    import itertools

    import pinocchio as pin

    pairs = itertools.pairwise(poses)
    return np.array([np.linalg.norm(pin.difference(model, p, q)[6:]) for p, q in pairs])


def test_mmik_fades_a_switch_of_controllers_in_the_full_body(switched):
    """A switch (a blend of 0 s) changes the SRB's controller from one step to the next;
    x_bar must fade from A's pose (its clock run on) to B's over ``SWITCH_FADE_S``,
    with no pose jump at the switch, and be B's own after the fade."""
    from mmik.targets import SWITCH_FADE_S, rollout_targets, switch_fades

    _, roll, clips, _ = switched
    character = load_motion("walk").character
    faded = rollout_targets(roll, character, clips)
    (rows, previous, _, weight), *more = switch_fades(roll, SWITCH_FADE_S)
    assert not more
    assert previous == 0
    assert np.all(np.diff(weight) > 0)
    assert 0 < weight[0] < 0.2
    assert weight[-1] > 0.8
    hard = rollout_targets(roll, character, clips, switch_fade_s=0.0)
    k = rows[0]
    steps_faded = _pose_steps(character.model, faded.pose)
    typical = np.median(steps_faded[: k - 1])
    assert _pose_steps(character.model, hard.pose)[k - 1] > 5 * typical  # the pose jump
    assert steps_faded[k - 1 : rows[-1]].max() < 3 * typical
    after = np.arange(rows[-1] + 1, roll.num_steps)
    np.testing.assert_array_equal(faded.pose[after], hard.pose[after])


def test_the_streaming_mmik_fades_a_switch_as_the_batch_does(switched, monkeypatch):
    """srb-live's MMIK (``mmik.stream``) fed the switched rollout state by state: no
    jump of the solved pose at the switch with the fade, one without it."""
    import mmik.stream as stream_module
    from mmik.stream import StreamingRetargeter
    from srb_env.sim.simulation import Snapshot

    raw, roll, _, triples = switched
    names = [n for n in Snapshot._fields if hasattr(roll, n) and n != "reference"]

    def solved() -> np.ndarray:
        stream = StreamingRetargeter(*triples[0], raw.terrain_config)
        stream.add_clip(*triples[1])
        out = []
        for t in range(roll.num_steps):
            row = type("Row", (), {n: getattr(roll, n)[t] for n in names})()
            mix = (
                tuple(roll.controller[t]),
                float(roll.blend_weight[t]),
                tuple(roll.clip_time_s[t]),
            )
            out.append(stream.step(row, mix)[0])
        return np.array(out)

    model = triples[0][0].character.model
    k = int(np.flatnonzero(roll.controller[1:, 0] != roll.controller[:-1, 0])[0]) + 1
    steps = _pose_steps(model, solved())
    typical = np.median(steps[: k - 1])
    monkeypatch.setattr(stream_module, "SWITCH_FADE_S", 1e-9)
    hard = _pose_steps(model, solved())
    assert hard[k - 1] > 3 * typical
    assert steps[k - 1 : k + 12].max() < 0.6 * hard[k - 1]


def test_a_blend_mixes_gains_leads_capture_and_takeoff_and_hands_over_clock_and_limits():
    import dataclasses

    import gymnasium as gym

    from srb_env.sim.config import Steering
    from srb_env.task.phase import PhaseParams
    from trainers.blended_policy import BlendedController, Controller

    walk_steer = Controller.load("walk_steer")
    assert walk_steer.steering == (30.0, False)  # its policy file's run-time lead
    run_steer = Controller.load("run_steer")  # trained without yaw gains: its kp, kd
    np.testing.assert_array_equal(run_steer.gains, [run_steer.kp, run_steer.kd] * 2)
    own_clock = walk_steer.phase_params
    assert own_clock.signed_stride  # as trained
    assert own_clock.early_scale == 2.0  # its policy file's early-contact rule
    clock = PhaseParams(beta=0.7, early_scale=1.5, signed_stride=True).checked()
    stiff = dataclasses.replace(
        run_steer,
        kp_yaw=900.0,
        kd_yaw=90.0,
        steering=Steering(40.0, True),
        phase_params=clock,
        capture_gain=0.8,
        takeoff_yaw_gain=2.0,
        max_normal_force_n=900.0,
        qp_yaw_weight=0.3,
    )
    assert walk_steer.capture_gain == 0.5  # as trained
    assert walk_steer.takeoff_yaw_gain == 0.0
    assert (walk_steer.max_normal_force_n, walk_steer.qp_yaw_weight) == (None, 1.0)
    env_id, kwargs = walk_steer.policy.env_for(None, {"heading_commands": None})
    env = gym.make(env_id, **kwargs).unwrapped
    obs, _ = env.reset(seed=3)
    driver = BlendedController(env, [walk_steer, stiff])
    driver.start(stiff.name, 0.5)
    seen = []
    for _ in range(120):
        action = driver(obs)
        if driver.blending:
            weight = driver.state()[1]
            gains = env.simulation._constants.gains
            expected = (1 - weight) * walk_steer.gains + weight * stiff.gains
            np.testing.assert_allclose(
                [gains.kp, gains.kd, gains.kp_yaw, gains.kd_yaw], expected, rtol=1e-12
            )
            lead_deg, inside_stance = env.simulation.steering
            assert lead_deg == pytest.approx(30.0 + 10.0 * weight, rel=1e-12)
            assert inside_stance == (weight >= 0.5)  # the gate of the larger weight
            assert env.task.phase_params == (own_clock if weight < 0.5 else clock)
            capture = env.simulation._constants.capture_s_per_sqrt_m * np.sqrt(9.80665)
            assert capture == pytest.approx(0.5 * (1 - weight) + 0.8 * weight, rel=1e-9)
            takeoff = env.simulation._constants.takeoff_yaw_gain
            assert takeoff == pytest.approx(2.0 * weight, rel=1e-12)
            qp = env.simulation.srb.qp.settings  # the contact limits of the larger weight
            assert (qp.max_normal_force_n, qp.yaw_weight) == (
                (None, 1.0) if weight < 0.5 else (900.0, 0.3)
            )
            seen.append(weight)
        obs, *_ = env.step(action)
        driver.after_step()
    assert any(0.0 < w < 0.5 for w in seen)  # checked inside the blend, on both sides
    assert any(0.5 < w < 1.0 for w in seen)
    assert env.simulation.steering == (40.0, True)  # B's own after the handover
    assert env.task.phase_params == clock
    assert env.simulation._constants.capture_s_per_sqrt_m == pytest.approx(0.8 / np.sqrt(9.80665))
    assert env.simulation.srb.qp.settings.max_normal_force_n == 900.0
    assert env.simulation._constants.takeoff_yaw_gain == 2.0
    env.reset(seed=3)
    assert env.simulation._constants.takeoff_yaw_gain == 0.0
    assert env.simulation.srb.qp.settings.max_normal_force_n is None
    assert env.simulation.steering == (30.0, False)  # a reset restores the configured
    assert env.task.phase_params == own_clock
