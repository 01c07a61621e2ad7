"""Per corpus clip: plausible contacts, no flight in walks, the turn within 3 degrees; and
the clip settings reaching every reader (docs/reference-motion.md)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pinocchio as pin
import pytest

from srb_env.motion import load_motion
from srb_env.reference import build_reference
from srb_env.reference.clip import load_clip, prepare_clip, rest_pose_frames
from srb_env.reference.clip_settings import ClipSettings, sidecar_path
from srb_env.reference.ground import contact_issues
from srb_env.reference.summary import summarize
from tests.clip_corpus import CMU_131_02, CORPUS, _cmu

TURN_TOLERANCE_DEG = 3.0


@pytest.fixture(scope="module", params=CORPUS, ids=[c.name for c in CORPUS])
def corpus_clip(request):
    entry = request.param
    return entry, prepare_clip(entry.make(), ClipSettings(**entry.settings))


def test_contacts_are_plausible(corpus_clip):
    entry, clip = corpus_clip
    assert clip.warnings == ()
    ref = clip.ref
    # Every foot has stances, and every cycle (or the whole take) has a stance.
    assert ref.contact.any(axis=0).all()
    s = summarize(ref)
    assert min(s.touchdowns.values()) >= 1
    if entry.walk:
        assert s.flight_time_s == 0.0


def test_turn_is_measured_within_three_degrees(corpus_clip):
    entry, clip = corpus_clip
    if entry.known_turn_deg is None:
        pytest.skip("no known turn")
    assert clip.ref.turn_deg == pytest.approx(entry.known_turn_deg, abs=TURN_TOLERANCE_DEG)


def test_rising_floor_and_floating_feet_keep_the_stances():
    """The floor rising 8 cm over the take, or feet never reaching z = 0, used to leave
    flight in a walk (0.62 s and 1.26 s in the issue's takes) and stance only at the start."""
    for motion in (_cmu(rise_m=0.08), _cmu(lift_m=0.06)):
        clip = prepare_clip(motion, ClipSettings(loop="open"))
        ref = clip.ref
        assert summarize(ref).flight_time_s == 0.0
        half = ref.num_frames // 2
        assert ref.contact[half:].any(axis=0).all()  # stances in the second half too
        # The ground follows the floor: it rises with it.
        rise = ref.ground_height_m[-100:].mean() - ref.ground_height_m[:100].mean()
        flat = prepare_clip(_cmu(), ClipSettings(loop="open")).ref
        flat_rise = flat.ground_height_m[-100:].mean() - flat.ground_height_m[:100].mean()
        assert rise - flat_rise == pytest.approx(
            0.08 if motion.name.endswith("rising") else 0.0, abs=0.02
        )


def test_fixed_thresholds_that_leave_a_false_flight_are_warned_with_frames():
    motion = load_motion(CMU_131_02)
    ref = build_reference(motion, ClipSettings(height_threshold_m=0.03, speed_threshold_mps=0.3))
    issues = contact_issues(motion.name, ref.contact, ref.com_vel_mps, ref.dt_s, ref.loop)
    assert issues
    assert "frames" in issues[0]
    assert "height_threshold_m" in issues[0]


def test_adapted_thresholds_are_reported_and_fixed_ones_kept():
    motion = load_motion(CMU_131_02)
    adapted = build_reference(motion)
    assert adapted.contact_params.height_threshold_m > 0.05  # the feet sit higher
    fixed = build_reference(motion, ClipSettings(height_threshold_m=0.1))
    assert fixed.contact_params.height_threshold_m == 0.1


def test_leading_rest_pose_frame_is_dropped_with_a_message():
    motion = load_motion(CMU_131_02)
    q = np.array(motion.q)
    q[0, 7:] = pin.neutral(motion.character.model)[7:]  # a T-pose frame 0
    q[0, 0] += 0.2  # offset like a calibration frame
    import dataclasses

    posed = dataclasses.replace(motion, q=q)
    assert rest_pose_frames(posed) == 1
    clip = prepare_clip(posed, ClipSettings(loop="open"))
    assert clip.motion.num_frames == motion.num_frames - 1
    assert any("rest-pose" in m for m in clip.messages)
    kept = prepare_clip(posed, ClipSettings(loop="open", trim_start=0))
    assert kept.motion.num_frames == motion.num_frames


def test_open_take_is_looped_automatically_and_overridable():
    clip = load_clip(CMU_131_02)
    assert clip.motion.loop
    assert "looping the stride" in clip.messages[0]
    assert 0.7 < clip.ref.duration_s < 1.6  # one stride
    assert summarize(clip.ref).flight_time_s == 0.0
    open_clip = load_clip(CMU_131_02, {"loop": "open"})
    assert not open_clip.motion.loop
    assert open_clip.motion.num_frames == 1247


def test_settings_reach_the_env_and_the_rollout_record(tmp_path):
    env = gym.make("SRBTrack-v0", motion=str(CMU_131_02), clip={"loop": "open"}).unwrapped
    assert not env.simulation.ref.loop
    assert env.config()["clip"]["loop"] == "open"
    assert env.simulation.motion.clip_settings["loop"] == "open"
    from srb_env.rollout_file import motion_meta

    meta = motion_meta(env.simulation.motion, env.simulation.ref)
    assert meta["clip"]["loop"] == "open"
    # The env's reference is the one srb-ref builds with the same settings.
    assert load_clip(CMU_131_02, {"loop": "open"}).ref.key == env.simulation.ref.key
    with pytest.raises(ValueError, match="unknown key"):
        gym.make("SRBTrack-v0", motion=str(CMU_131_02), clip={"height": 0.1})


def test_sidecar_settings_are_read_and_overridden(tmp_path):
    clip_file = tmp_path / "take.bvh"
    clip_file.write_bytes(CMU_131_02.read_bytes())
    sidecar_path(clip_file).write_text(json.dumps({"loop": "open", "height_threshold_m": 0.1}))
    clip = load_clip(clip_file)
    assert not clip.motion.loop
    assert clip.ref.contact_params.height_threshold_m == 0.1
    assert any("settings from" in m for m in clip.messages)
    over = load_clip(clip_file, {"height_threshold_m": 0.08})
    assert over.ref.contact_params.height_threshold_m == 0.08
    assert not over.motion.loop
    env = gym.make("SRBTrack-v0", motion=str(clip_file)).unwrapped
    assert env.config()["clip"]["height_threshold_m"] == 0.1


def test_mmik_reads_the_clip_with_the_rollouts_recorded_settings():
    """A rollout of the open take names its settings; mmik rebuilds that reference (the
    default settings would loop a stride, another key)."""
    from types import SimpleNamespace

    from mmik.identity import load_rollout_motion
    from srb_env.rollout_file import motion_meta

    clip = load_clip(CMU_131_02, {"loop": "open"})
    rollout = SimpleNamespace(meta={"motion": motion_meta(clip.motion, clip.ref)})
    motion, ref = load_rollout_motion(rollout, "rollout.npz")
    assert ref.key == clip.ref.key
    assert not motion.loop


def test_open_take_episodes_start_in_its_moving_part():
    """Resets into the final standing pose survive without a policy and teach nothing
    (the open take's one survivor in the issue); an open clip's resets exclude its ends."""
    env = gym.make("SRBTrack-v0", motion=str(CMU_131_02), clip={"loop": "open"}).unwrapped
    start, end = env.simulation.clip.reset_window_s
    assert 1.0 < start < end < env.simulation.ref.duration_s - 0.5
    taus = [env.reset(seed=seed)[1]["reference_time_s"] for seed in range(12)]
    assert min(taus) >= start
    assert max(taus) <= end
