"""Reference SRB motion: COM, contacts, loop continuity, orientation, cache."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from srb_env.motion.motion import Motion
from srb_env.reference import (
    ContactParams,
    build_reference,
    cache,
    load_reference,
    sample_reference,
)
from srb_env.reference.loop_closure import cycle_translation_m
from srb_env.reference.summary import summarize


def _pin_com(motion: Motion) -> np.ndarray:
    model, data = motion.character.model, motion.character.model.createData()
    return np.stack([pin.centerOfMass(model, data, q) for q in motion.q])


def test_com_equals_pinocchio_on_an_open_clip(walk):
    open_walk = Motion(
        "walk_open", walk.source, walk.character, walk.dt_s, walk.q.copy(), loop=False
    )
    ref = build_reference(open_walk)
    expected = _pin_com(walk)
    expected[:, 2] -= ref.ground_height_m
    np.testing.assert_allclose(ref.com_pos_m, expected, atol=1e-12)


def test_loop_com_differs_from_pinocchio_by_at_most_the_seam_residual(clip):
    ref = build_reference(clip)
    com = _pin_com(clip)
    com[:, 2] -= ref.ground_height_m
    seam = np.linalg.norm(com[0] + cycle_translation_m(clip, 0.0) - com[-1])
    assert seam < 0.05  # the shipped loops close within 5 cm
    err = np.linalg.norm(ref.com_pos_m - com, axis=1)
    assert err[0] == pytest.approx(0.0, abs=1e-12)
    assert err.max() <= seam + 1e-12


def test_com_velocity_is_the_derivative_of_com(clip):
    ref = build_reference(clip)
    fd = np.gradient(ref.com_pos_m, ref.dt_s, axis=0)[1:-1]
    scale = np.abs(ref.com_vel_mps).max()
    assert np.abs(fd - ref.com_vel_mps[1:-1]).max() < 0.15 * scale


def test_walk_contacts_match_hand_checked_frames(walk):
    # From the toe/heel heights of humanoid3d_walk.txt: the left toe and heel are 3-30 cm
    # up over frames 3-15 while the right foot is flat; mirrored over frames 22-34; the
    # left heel is down (1.2 cm) at frame 18 and the right at frame 37: double stance.
    contact = build_reference(walk).contact
    left, right = contact[:, 0], contact[:, 1]
    assert not left[3:16].any()
    assert right[3:16].all()
    assert not right[22:35].any()
    assert left[22:35].all()
    assert contact[[0, 18, 37, 38]].all()


def test_gaits_have_their_phases(clip):
    summary = summarize(build_reference(clip))
    if clip.name == "walk":  # alternates single and double stance, never flies
        assert summary.flight_time_s == 0
        assert 0 < summary.double_stance_fraction < 0.3
        assert all(0.5 < f < 0.65 for f in summary.stance_fraction.values())
        assert summary.mean_speed_mps == pytest.approx(0.98, abs=0.05)
    elif clip.name == "run":  # flight phases between single stances
        assert summary.double_stance_fraction == 0
        assert summary.flight_time_s > 0.3
        assert all(0.1 < f < 0.35 for f in summary.stance_fraction.values())
    else:  # jump: a long flight, landing on both feet
        assert summary.flight_time_s > 0.4
        assert summary.touchdowns == {"left": 2, "right": 2} or summary.double_stance_fraction > 0.6


def test_loop_plays_on_without_a_jump_at_the_wrap(clip):
    ref = build_reference(clip)
    period, eps = ref.duration_s, 1e-7
    times = np.array([k * period + s for k in (1, 2, 5) for s in (-eps, eps)])
    s = sample_reference(ref, times)
    for a, b in ((0, 1), (2, 3), (4, 5)):
        assert np.linalg.norm(s.com_pos_m[a] - s.com_pos_m[b]) < 1e-5
        assert np.linalg.norm(s.foot_pos_m[a] - s.foot_pos_m[b]) < 1e-5
        assert np.abs(s.foot_yaw_rad[a] - s.foot_yaw_rad[b]).max() < 1e-5
        assert np.linalg.norm(s.rot[a] - s.rot[b]) < 1e-5
    # The root advances by one cycle displacement per cycle.
    t = np.array([0.3, 0.3 + period, 0.3 + 4 * period])
    com = sample_reference(ref, t).com_pos_m
    np.testing.assert_allclose(com[1] - com[0], ref.cycle_offset_m, atol=1e-12)
    np.testing.assert_allclose(com[2] - com[0], 4 * ref.cycle_offset_m, atol=1e-12)


def test_phase_covers_the_cycle(walk):
    ref = build_reference(walk)
    t = np.linspace(0, 3 * ref.duration_s, 301)
    phase = sample_reference(ref, t).phase_rad
    assert phase.min() >= 0
    assert phase.max() < 2 * np.pi
    np.testing.assert_allclose(phase, ref.phase(t), atol=1e-9)


def test_srb_orientation_is_upright_and_carries_the_angular_momentum(clip):
    ref = build_reference(clip)
    up = ref.rot[:, :, 2]
    assert np.degrees(np.arccos(up[:, 2].clip(-1, 1))).max() < 20  # within 20 deg of vertical
    np.testing.assert_allclose(
        np.einsum("tij,tkj->tik", ref.rot, ref.rot), np.eye(3)[None].repeat(len(up), 0), atol=1e-9
    )
    # Integrating the angular velocity reproduces the orientation (closure included).
    step = np.einsum("tji,tjk->tik", ref.rot[:-1], ref.rot[1:])
    omega_body = np.array([pin.log3(r) for r in step]) / ref.dt_s
    omega_world = np.einsum("tij,tj->ti", ref.rot[:-1], omega_body)
    mid = 0.5 * (ref.ang_vel_radps[1:] + ref.ang_vel_radps[:-1])
    assert np.abs(omega_world - mid).max() < 0.2 * max(np.abs(mid).max(), 1.0)


def test_contact_thresholds_are_overridable(walk):
    strict = build_reference(walk, ContactParams(height_threshold_m=0.005, speed_threshold_mps=0.5))
    loose = build_reference(walk)
    assert strict.contact.sum() < loose.contact.sum()
    assert strict.key != loose.key
    with pytest.raises(ValueError, match="height_threshold_m = -1"):
        ContactParams(height_threshold_m=-1)


def test_cache_round_trip_is_exact_and_read_not_rebuilt(walk, monkeypatch):
    built = load_reference(walk)

    def no_rebuild(*args, **kwargs):
        raise AssertionError("the cached reference was rebuilt")

    monkeypatch.setattr("srb_env.reference.cache.build_reference", no_rebuild)
    cached = load_reference(walk)
    for name, value in built.arrays().items():
        np.testing.assert_array_equal(cached.arrays()[name], value, err_msg=name)
    assert cached.contact_params == built.contact_params
    assert cached.loop is True


def test_a_cache_file_written_by_other_code_is_rebuilt(walk, tmp_path, monkeypatch):
    """The cache key does not change with the code (shipped deltas carry it), so each
    file records a digest of the code that built it; another digest means a rebuild."""
    monkeypatch.setenv("SRB_TRACK_CACHE", str(tmp_path))
    load_reference(walk)
    builds = []
    real_build = cache.build_reference
    monkeypatch.setattr(cache, "build_reference", lambda *a: builds.append(1) or real_build(*a))
    load_reference(walk)
    assert builds == []  # the same code: read
    monkeypatch.setattr(cache, "builder_digest", lambda: "another")
    load_reference(walk)
    assert builds == [1]  # other code wrote it: rebuilt (and rewritten)
    load_reference(walk)
    assert builds == [1]


def test_corrupt_cache_file_is_rebuilt(walk, tmp_path, monkeypatch):
    monkeypatch.setenv("SRB_TRACK_CACHE", str(tmp_path))
    ref = load_reference(walk)
    (path,) = (tmp_path / "reference").glob("walk-*.npz")
    path.write_bytes(path.read_bytes()[:100])
    again = load_reference(walk)
    np.testing.assert_array_equal(again.com_pos_m, ref.com_pos_m)


def test_the_reference_key_ignores_last_bit_noise_and_names_a_real_change(walk):
    """Builds of numpy or pinocchio differ in the last bits of a parsed quaternion; the
    key that shipped deltas and rollouts are checked against must not, and must still
    change with the clip."""
    import dataclasses

    from srb_env.reference.srb_reference import reference_key

    key = reference_key(walk, None)
    noisy = dataclasses.replace(walk, q=np.nextafter(walk.q, np.inf))
    assert not np.array_equal(noisy.q, walk.q)
    assert reference_key(noisy, None) == key
    moved = walk.q.copy()
    moved[5, 2] += 1e-6  # a root height 1 micron off in one frame
    assert reference_key(dataclasses.replace(walk, q=moved), None) != key
