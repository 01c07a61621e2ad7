"""Turning clips keep their turn: loop closure, playback along the arc, the env's reference,
the full body's seam, and straightening on request (docs/reference-motion.md)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from mmik.fullbody_reference import FullBodyReference
from srb_env.motion import write_bvh
from srb_env.motion.transform import turn_progressively
from srb_env.reference import build_reference, sample_reference
from srb_env.reference.clip import prepare_clip
from srb_env.reference.clip_settings import ClipSettings
from srb_env.sim.reference_clock import ReferenceClock
from srb_env.spatial import yaw_of

#: The synthetic clip's turn: the DeepMimic walk turned by 50 degrees a cycle. The walk
#: itself measures +1.3 degrees a cycle (played straight), so the known turn is 51.3.
ADDED_TURN_DEG = 50.0
WALK_OWN_TURN_DEG = 1.3


@pytest.fixture(scope="module")
def turning_walk(walk):
    return turn_progressively(walk, np.radians(ADDED_TURN_DEG) / walk.duration_s)


@pytest.fixture(scope="module")
def turning_ref(turning_walk):
    return build_reference(turning_walk)


def test_turn_per_cycle_is_measured_and_kept(turning_ref):
    known = ADDED_TURN_DEG + WALK_OWN_TURN_DEG
    assert turning_ref.turn_deg == pytest.approx(known, abs=3.0)
    assert np.degrees(turning_ref.cycle_yaw_rad) == pytest.approx(known, abs=3.0)
    # Only the rest is drift: the walk's own (4.2 deg), not the turn (it was 52 deg).
    assert turning_ref.loop_drift_deg < 6.0


def test_straight_clips_stay_straight(walk):
    ref = build_reference(walk)
    assert ref.turn_deg == pytest.approx(WALK_OWN_TURN_DEG, abs=0.5)
    assert ref.cycle_yaw_rad == 0.0


def test_playback_turns_cycle_after_cycle_without_swinging_back(turning_ref):
    period = turning_ref.duration_s
    times = np.linspace(0.0, 5 * period, 1501)
    s = sample_reference(turning_ref, times)
    yaw = np.unwrap(yaw_of(s.rot))
    per_cycle = np.degrees(yaw[300::300] - yaw[:-300:300])
    np.testing.assert_allclose(per_cycle, np.degrees(turning_ref.cycle_yaw_rad), atol=1e-6)
    # No swing back at any seam: the heading rate is of one sign throughout.
    assert np.diff(yaw).min() > 0.0
    # Positions and velocities go on continuously across every seam.
    eps = 1e-7
    seams = np.array([k * period + d for k in (1, 2, 4) for d in (-eps, eps)])
    w = sample_reference(turning_ref, seams)
    for a in (0, 2, 4):
        assert np.linalg.norm(w.com_pos_m[a] - w.com_pos_m[a + 1]) < 1e-5
        assert np.linalg.norm(w.com_vel_mps[a] - w.com_vel_mps[a + 1]) < 1e-3
        assert np.linalg.norm(w.foot_pos_m[a] - w.foot_pos_m[a + 1]) < 1e-5
        assert np.abs(w.foot_yaw_rad[a] - w.foot_yaw_rad[a + 1]).max() < 1e-5


def test_path_is_an_arc_not_a_line(turning_ref):
    """Over a full turn's worth of cycles the COM comes back near its start."""
    cycles = round(360.0 / np.degrees(turning_ref.cycle_yaw_rad))
    com = sample_reference(turning_ref, [0.0, cycles * turning_ref.duration_s]).com_pos_m
    travelled = cycles * np.linalg.norm(turning_ref.cycle_offset_m)
    assert np.linalg.norm(com[1, :2] - com[0, :2]) < 0.1 * travelled


def test_touchdown_targets_follow_the_arc(turning_ref):
    """The swing feet aim where the turned reference puts the next cycle's touch-down."""
    clock = ReferenceClock(turning_ref)
    tau = 2.4 * turning_ref.duration_s
    touchdowns = clock.next_touchdowns_s(tau)
    pos, yaw = clock.landing(touchdowns, tau)
    at = sample_reference(turning_ref, touchdowns)
    for j in range(2):
        np.testing.assert_allclose(pos[j], at.foot_pos_m[j, j], atol=1e-9)
        assert yaw[j] == pytest.approx(at.foot_yaw_rad[j, j], abs=1e-9)


def test_full_body_seam_follows_the_arc(turning_walk, turning_ref):
    """The pelvis heading advances by the turn across each seam, with no swing back (it
    swung back about 30 degrees, up to 15 in one frame, when cycles were translations)."""
    body = FullBodyReference(turning_walk, turning_ref)
    period, dt = turning_ref.duration_s, turning_walk.dt_s
    times = np.arange(0.5 * period, 3.5 * period, dt)
    q = body.poses(times)
    xyzw = q[:, 3:7]
    pelvis_yaw = np.unwrap(
        np.arctan2(
            2 * (xyzw[:, 3] * xyzw[:, 2] + xyzw[:, 0] * xyzw[:, 1]),
            1 - 2 * (xyzw[:, 1] ** 2 + xyzw[:, 2] ** 2),
        )
    )
    step_deg = np.degrees(np.diff(pelvis_yaw))
    one_cycle = round(period / dt)
    # Within three frames of each seam (the clip itself jumps 7 degrees mid-cycle).
    near_seams = np.concatenate(
        [np.arange(k - 3, k + 3) for k in range(one_cycle // 2, len(step_deg) - 3, one_cycle)]
    )
    assert np.abs(step_deg[near_seams]).max() < 3.0
    advance = np.degrees(pelvis_yaw[one_cycle:] - pelvis_yaw[:-one_cycle])
    np.testing.assert_allclose(advance, np.degrees(turning_ref.cycle_yaw_rad), atol=6.0)
    # The root positions stay continuous across the seams too.
    assert np.linalg.norm(np.diff(q[:, :2], axis=0), axis=1).max() < 3 * 1.5 * dt


def test_straighten_plays_a_turning_clip_straight(turning_walk):
    ref = build_reference(turning_walk, ClipSettings(turn="straighten"))
    assert ref.cycle_yaw_rad == 0.0
    assert ref.turn_deg == pytest.approx(ADDED_TURN_DEG + WALK_OWN_TURN_DEG, abs=3.0)


def test_small_turns_are_noise_unless_kept(walk):
    slight = turn_progressively(walk, np.radians(4.0) / walk.duration_s)
    assert build_reference(slight).cycle_yaw_rad == 0.0
    kept = build_reference(slight, ClipSettings(turn="keep"))
    assert np.degrees(kept.cycle_yaw_rad) == pytest.approx(4.0 + WALK_OWN_TURN_DEG, abs=0.5)


@pytest.mark.parametrize("anchor", ["world", "body", "root"])
def test_env_reference_follows_the_arc(turning_walk, tmp_path, anchor):
    """The env's reference (a turning BVH clip) turns cycle after cycle, with every anchor."""
    path = write_bvh(tmp_path / "walk_turning.bvh", turning_walk)
    # BVH has no loop flag: the clip settings say this one is a cycle.
    env = gym.make(
        "SRBTrack-v0", motion=str(path), clip={"loop": "loop"}, reference_anchor=anchor
    ).unwrapped
    ref = env.simulation.ref
    assert np.degrees(ref.cycle_yaw_rad) == pytest.approx(ADDED_TURN_DEG + WALK_OWN_TURN_DEG, abs=3)
    period = ref.duration_s

    def heading_at(tau: float) -> float:
        env.reset(seed=0, options={"reference_time_s": tau})
        return env.simulation.reference.yaw_rad

    for k in (1, 2):  # continuous across each seam: no swing back
        assert heading_at(k * period - 1e-6) == pytest.approx(
            heading_at(k * period + 1e-6), abs=1e-4
        )
    turned = np.degrees(heading_at(2.5 * period) - heading_at(0.5 * period))
    assert turned == pytest.approx(2 * np.degrees(ref.cycle_yaw_rad), abs=1e-6)
    # A step later the reference is where the clip's playback puts it (same arc).
    env.reset(seed=0, options={"reference_time_s": 1.9 * period})
    env.step(np.zeros(env.action_space.shape, np.float32))
    assert env.simulation.reference.yaw_rad == pytest.approx(
        env.simulation.clock.at(env.simulation.reference_time_s).yaw_rad, abs=0.05
    )


def test_straighten_setting_undoes_the_turn_of_the_clip(turning_walk):
    clip = prepare_clip(turning_walk, ClipSettings(turn="straighten"))
    assert abs(clip.ref.turn_deg) < 1.0
    assert any("straightened (it turned +51.3 deg)" in m for m in clip.messages)
    s = sample_reference(clip.ref, [0.5 * clip.ref.duration_s, 4.5 * clip.ref.duration_s])
    assert abs(np.degrees(yaw_of(s.rot[1]) - yaw_of(s.rot[0]))) < 1e-6


def test_mean_speed_of_a_turning_loop_is_along_its_arc(walk, turning_ref):
    from srb_env.reference.schedule import mean_speed_mps

    straight = mean_speed_mps(build_reference(walk))
    assert mean_speed_mps(turning_ref) == pytest.approx(straight, rel=0.02)


def test_the_gait_sway_of_heading_is_the_clip_s_own_not_its_turn(walk, turning_ref):
    """srb-eval's gait-aligned heading error subtracts the clip's yaw sway: periodic,
    of zero mean over a cycle, the straight walk's own deviation from its mean heading,
    and the same for the walk turned 50 degrees a cycle (a steady turn is not sway)."""
    from trainers.episodes import gait_sway_rad

    straight = ReferenceClock(build_reference(walk))
    times, sway = gait_sway_rad(straight)
    assert times[0] == pytest.approx(0.0)
    assert abs(np.mean(sway)) < np.radians(0.3)
    yaw = np.unwrap(yaw_of(sample_reference(straight.ref, times).rot))
    np.testing.assert_allclose(sway, yaw - yaw.mean(), atol=np.radians(0.5))
    assert np.degrees(np.abs(sway).mean()) == pytest.approx(4.2, abs=0.3)
    _, turned = gait_sway_rad(ReferenceClock(turning_ref))
    np.testing.assert_allclose(turned, sway, atol=np.radians(1.5))
