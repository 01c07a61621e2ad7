"""srb-live's blended controller switches, without a browser: the weight over the blend,
the controllers at either end as they run alone, a switch asked during a blend, bad
blend values, the stream's targets against the batch's, and the recording through
``mmik retarget``."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pinocchio as pin
import pytest

from mmik.fullbody_reference import FullBodyReference
from mmik.resample import resample_rollout
from mmik.targets import ClipTargets, rollout_targets
from srb_env.reference.blend import TRANSITION_LEAD_S
from srb_env.rollout_file import load_rollout
from srb_env.spatial import heading_rad
from srb_live.session import (
    MAX_BLEND_S,
    LiveInputError,
    LiveSession,
    build_controller,
    world_options,
)

#: walk_steer into run_steer: controllers trained alike (docs/steering.md).
A, B, C = "walk_steer", "run_steer", "jump_steer"
BLEND_S = 0.5
#: The phase clock runs at 0.5-2x (eq. 5, the signed stride rule).
RATE_RANGE = (0.5, 2.0)
_FIELDS = ("com_pos_m", "rot", "lin_vel_mps", "contact", "foot_pos_m", "reference_time_s")


def _run(session: LiveSession, steps: int, poses: list | None = None) -> list:
    """``steps`` steps; with ``poses``, the full body of every second step appended."""
    reports = []
    for _ in range(steps):
        reports.append(session.step())
        assert reports[-1].fell is None
        if poses is not None and reports[-1].snapshot.steps % 2 == 0:
            poses.append(session.full_body(reports[-1].snapshot))
    return reports


def _plain(name: str, steps: int) -> dict[str, np.ndarray]:
    """``name`` alone on its own live env from its reset (as the hard switch starts it)."""
    c = build_controller(name, world_options("flat", None))
    obs, _ = c.env.reset(seed=0, options={"reference_time_s": 0.0})
    for _ in range(steps):
        obs, *_ = c.env.step(c.policy(obs, c.action_size))
    rollout = c.env.rollout()
    return {k: getattr(rollout, k) for k in _FIELDS}


def _wait_for_the_gait_event(session: LiveSession, poses: list | None = None) -> None:
    """Step while a transition waits for its gait event (a blend starts at A's next
    touch-down, at most a cycle of A later)."""
    driver = session.controller.driver
    while driver.in_transition and not driver.blending:
        _run(session, 1, poses)


def _steps_of_blend(
    session: LiveSession, limit: int, poses: list | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Step until the blend hands over (``poses`` as ``_run``'s); the recorded weight and
    reference time of its steps."""
    driver = session.controller.driver
    _wait_for_the_gait_event(session, poses)
    steps = 0
    while driver.blending:
        _run(session, 1, poses)
        steps += 1
        assert steps < limit
    rollout = session.controller.env.rollout()
    return rollout.blend_weight[-steps:], rollout.reference_time_s[-steps:]


@pytest.fixture(scope="module")
def blended(tmp_path_factory):
    """A session: 40 steps of walk_steer, a 0.5 s blend into run_steer, 40 steps after
    it has handed over; its weights over the blend, the steps after and the full body
    of every second step (the recording is the session's)."""
    with pytest.MonkeyPatch.context() as patch:  # the tests' reference cache (conftest)
        patch.setenv("SRB_TRACK_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        return _blended()


def _blended():
    session = LiveSession(A, "flat")
    session.set_blend(BLEND_S)
    poses = []
    _run(session, 40, poses)
    assert session.switch(B) is None  # trained alike: nothing to warn about
    assert session.active == B
    assert session.clip_name == "walk->run"
    weights, taus = _steps_of_blend(session, 200, poses)
    after = _run(session, 40, poses)
    return session, weights, taus, after, np.array(poses)


def test_the_weight_rises_from_0_to_1_over_blend_s_of_reference_time(blended):
    session, weights, taus, *_ = blended
    assert 0 < weights[0] < 0.05
    assert (np.diff(weights) >= 0).all()
    assert weights[-1] == 1.0
    u = taus - TRANSITION_LEAD_S  # reference time since the blend began
    first_full = int(np.argmax(weights == 1.0))
    step_u = np.diff(u).max()
    assert BLEND_S <= u[first_full] <= BLEND_S + step_u
    # at 60 Hz: blend_s of reference time at the phase clock's rate
    rate = np.diff(u[: first_full + 1]).mean() * 60.0
    assert RATE_RANGE[0] <= rate <= RATE_RANGE[1]
    assert first_full + 1 == pytest.approx(BLEND_S * 60.0 / rate, abs=1.0)
    x = np.clip(u[:first_full] / BLEND_S, 0, 1)
    np.testing.assert_allclose(weights[:first_full], x * x * (3 - 2 * x), atol=1e-12)
    # the page's plot (history column 5) shows the same weights
    plotted = np.array(session.history)[:, 5]
    shown = plotted[np.isfinite(plotted)]
    np.testing.assert_array_equal(shown[-len(weights) :], weights)


def test_before_the_blend_the_session_is_walk_steer_alone_bit_for_bit(blended):
    session, *_ = blended
    rollout = session.controller.env.rollout()
    plain = _plain(A, 40)
    for key, value in plain.items():
        np.testing.assert_array_equal(getattr(rollout, key)[:40], value, err_msg=key)
    assert (rollout.controller[:40] == 0).all()
    assert (rollout.blend_weight[:40] == 0).all()


def test_after_the_handover_run_steer_acts_alone_on_its_own_clip(blended):
    session, _, _, after, _ = blended
    driver = session.controller.driver
    b = driver.index(B)
    rollout = session.controller.env.rollout()
    tail = slice(-len(after), None)
    assert (rollout.controller[tail] == b).all()
    assert (rollout.blend_weight[tail] == 0).all()
    # the env plays run_steer's own clip (placed where the blend left it), at its own time
    clip, played = driver.controllers[b].ref, session.controller.base.simulation.clock.ref
    assert played.name == clip.name
    assert played.loop
    np.testing.assert_array_equal(played.contact, clip.contact)
    np.testing.assert_array_equal(rollout.clip_time_s[tail, 1], rollout.reference_time_s[tail])
    # and the action is run_steer's policy on the env's own observation, bit for bit
    obs = session._obs
    policy = driver.controllers[b].policy
    np.testing.assert_array_equal(driver(obs), policy(obs, session.controller.action_size))
    gains = session.controller.base.simulation._constants.gains
    np.testing.assert_array_equal(
        [gains.kp, gains.kd, gains.kp_yaw, gains.kd_yaw], driver.controllers[b].gains
    )
    # its own take-off yaw rule, which walk_steer (trained without it) did not run under
    assert driver.controllers[b].takeoff_yaw_gain == 2.0
    assert driver.controllers[driver.index(A)].takeoff_yaw_gain == 0.0
    assert session.controller.base.simulation._constants.takeoff_yaw_gain == 2.0


def test_the_full_body_goes_through_the_blend_and_the_handover_without_a_jump(blended):
    session, *_, poses = blended
    model = session.retargeter.model
    assert np.isfinite(poses).all()
    step = np.array([pin.difference(model, a, b) for a, b in itertools.pairwise(poses)])
    assert np.abs(step[:, :3]).max() < 0.15  # the root, m per frame at 30 fps
    # the joints within the run's own change per frame (under 0.9 rad); reading B's clip
    # at the blend clip's time at the handover jumps 1.5 rad
    assert np.abs(step[:, 6:]).max() < 1.2


def test_a_blend_of_0_is_a_hard_switch_to_the_controller_alone_bit_for_bit():
    session = LiveSession(A, "flat")
    _run(session, 10)
    session.set_blend(0.0)
    session.switch(B)
    assert session.controller.name == B
    assert session.blend_weight is None
    _run(session, 30)
    rollout = session.controller.env.rollout()
    for key, value in _plain(B, 30).items():
        np.testing.assert_array_equal(getattr(rollout, key), value, err_msg=key)


def test_a_switch_asked_during_a_blend_starts_when_it_hands_over():
    session = LiveSession(A, "flat")
    _run(session, 20)
    session.switch(B)
    _wait_for_the_gait_event(session)
    _run(session, 10)
    middle = session.blend_weight
    assert 0 < middle < 1
    note = session.switch(C)
    assert session.pending == C
    assert "once the blend into run_steer" in note
    assert session.switch(B) is None  # asked back: no wait
    assert session.pending is None
    session.switch(A)  # back to the start: waits as well
    assert session.pending == A
    session.switch(C)  # the latest asked wins
    # the blend into B goes on undisturbed, and then the blend into C begins
    steps = 0
    while (report := session.step()).note is None:
        assert report.fell is None
        steps += 1
        assert steps < 200
    steps += 1
    assert report.note.startswith("jump_steer takes over (asked during the blend)")
    simulation = session.controller.env.unwrapped.simulation
    assert simulation.steering == (20.0, False)  # run_steer's (walk_steer's: 30)
    weights = session.controller.env.rollout().blend_weight[-steps:]
    assert (np.diff(weights) >= 0).all()
    assert weights[0] > middle
    assert weights[-1] == 1.0
    assert session.active == C
    assert session.pending is None
    driver = session.controller.driver
    _wait_for_the_gait_event(session)
    assert session.mix[0] == (driver.index(B), driver.index(C))
    _steps_of_blend(session, 300)
    assert simulation.steering == (30.0, False)  # jump_steer's: it was trained with 30 deg
    rollout = session.controller.env.rollout()
    assert [c["policy"] for c in rollout.meta["controllers"]] == [A, B, C]
    # one recording throughout, the reference tracked without a jump
    jumps = np.linalg.norm(np.diff(rollout.tracking_com_pos_m, axis=0), axis=1)
    assert jumps.max() < 0.1


@pytest.mark.parametrize(
    "value", [-0.5, float("nan"), float("inf"), MAX_BLEND_S + 1, "0.5", True, None]
)
def test_bad_blends_are_refused_by_name_and_the_session_goes_on(value):
    session = LiveSession(A, "flat")
    with pytest.raises(LiveInputError, match=r"blend .* s: give 0 \(a hard switch\) to 5 s"):
        session.set_blend(value)
    assert session.blend_s == 0.5
    session.step()
    session.switch(B)
    assert session.blend_weight is not None


def test_the_stream_blends_the_clips_as_the_batch_does_and_the_recording_retargets(
    blended, tmp_path
):
    from mmik.cli import main as mmik_main
    from mmik.output import load_npz

    session, *_ = blended
    path = session.controller.env.save(tmp_path / "live.npz")
    rollout = load_rollout(path)
    assert rollout.meta["policy"] == A
    assert [c["policy"] for c in rollout.meta["controllers"]] == [A, B]
    assert (rollout.blend_weight > 0).sum() > 10
    # x_bar and Delta v of the stream are the batch's, row by row, blends included
    stream = session.retargeter
    assert len(stream.clips) == 2
    roll = resample_rollout(rollout, stream.dt_s)
    clips = [ClipTargets(FullBodyReference(m, r), r, d) for m, r, d in _clip_triples(stream)]
    batch = rollout_targets(roll, stream.character, clips)
    model = stream.model
    for t in range(roll.num_steps):
        mix = (tuple(roll.controller[t]), float(roll.blend_weight[t]), tuple(roll.clip_time_s[t]))
        row = type("Row", (), {"com_pos_m": roll.com_pos_m[t], "rot": roll.rot[t]})()
        pose, _ = stream.reference_pose(row, mix)
        assert np.abs(pin.difference(model, batch.pose[t], pose)).max() < 1e-9
    out = tmp_path / "live_full.npz"
    assert mmik_main(["retarget", str(path), "-o", str(out), "--deltas", A]) == 0
    q, *_ = load_npz(out)
    assert len(q) == roll.num_steps
    assert np.isfinite(q).all()


def _clip_triples(stream):
    """(motion, ref, deltas) of each of the stream's clips, read as ``mmik`` reads them."""
    from mmik.deltas import load_deltas
    from srb_env.locations import policies_dir
    from srb_env.reference.clip import load_clip

    out = []
    for name in (A, B):
        clip = load_clip("walk" if name == A else "run")
        out.append((clip.motion, clip.ref, load_deltas(policies_dir() / name / "deltas.npz")))
    assert [r.key for _, r, _ in out] == [c.ref.key for c in stream.clips]
    return out


def test_the_command_steers_through_a_blend_and_the_controller_after_it():
    """walk_steer holds a 45 deg command through the blend into run_steer (both
    root-anchored); run_steer, 1 s after the handover, turns by 30 deg to a new command
    of 15 deg within 2 s. (A 45 deg step at the handover itself is at the edge of what
    run_steer was trained on: it fell it in one installation and not in another.)"""
    session = LiveSession(A, "flat")
    session.set_heading(45.0)
    _run(session, 60)
    session.switch(B)
    _steps_of_blend(session, 200)
    _run(session, 60)
    assert abs(math.degrees(heading_rad(session.snapshot().rot)) - 45.0) < 15.0
    session.set_heading(15.0)
    headings = [math.degrees(heading_rad(r.snapshot.rot)) for r in _run(session, 120)]
    assert min(abs(h - 15.0) for h in headings) < 10.0
