"""MMIK: a rollout that follows the reference gives back the reference; contacts, centroidal
velocity, BVH round trip, deltas file, push term and the command's outputs."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pinocchio as pin
import pytest

from mmik.cli import main
from mmik.deltas import compute_deltas, load_deltas, save_deltas
from mmik.fullbody_reference import FullBodyReference
from mmik.output import load_npz
from mmik.quality import clip_quality, contact_point_positions, quality_report
from mmik.reference_rollout import reference_rollout
from mmik.retarget import retarget
from srb_env.motion import load_bvh_motion
from srb_env.reference import load_reference
from srb_env.rollout_file import load_rollout, save_rollout

#: Tolerances for the walk, with a margin over what it gives (the largest centroidal
#: velocity error is at the loop seam).
JOINT_MAX_RAD, JOINT_MEAN_RAD = 0.2, 0.06
CONTACT_CM = 1.5
CENTROIDAL_MEAN_MPS, CENTROIDAL_MAX_MPS = 0.12, 0.45
#: A baseline's drift from the clip's path (m/s, x and y): lagging, sideways.
DRIFT_MPS = np.array([-0.4, 0.15])


@pytest.fixture(scope="module")
def walk_setup(walk):
    ref = load_reference(walk)
    dt = ref.dt_s  # output frames on the clip's frames: phase bins hit frames exactly
    baseline = reference_rollout(walk, ref, 3 * ref.duration_s, dt)
    deltas = compute_deltas(baseline, walk, ref, num_bins=ref.frames_per_cycle, fps=1 / dt)
    rollout = reference_rollout(walk, ref, 2.0 * ref.duration_s, dt)
    return walk, ref, deltas, rollout, retarget(rollout, walk, ref, deltas)


def test_reference_rollout_gives_back_the_reference(walk_setup):
    walk, ref, deltas, rollout, result = walk_setup
    model = walk.character.model
    assert np.abs(deltas.com_frame).max() < 1e-9  # eq. 6 vanishes on the reference itself
    expected = FullBodyReference(walk, ref).poses(rollout.reference_time_s)
    err = np.array([pin.difference(model, a, b) for a, b in zip(expected, result.q, strict=True)])
    joints = np.abs(err[:, 6:])
    assert joints.max() < JOINT_MAX_RAD
    assert joints.mean() < JOINT_MEAN_RAD
    assert np.abs(err[:, :3]).max() < 0.02  # root position, m (local axes)
    points = contact_point_positions(walk.character, result.q)
    want = contact_point_positions(walk.character, expected)
    # stance points go onto the SRB's ground (z = 0); the reference's toe frames stand
    # 0.8-2 cm above it, and at toe-off its toe has moved off the SRB's point
    gap = np.linalg.norm(points - want, axis=-1)
    assert gap.mean() < 0.025
    assert gap.max() < 0.05
    assert result.converged.all()
    assert np.median(result.iterations) <= 4  # 3 with the stance weight at 1


def test_stance_points_on_srb_feet_and_velocity_matches(walk_setup):
    walk, _, deltas, _, result = walk_setup
    report = quality_report(result, walk.character)
    assert report["contact_target_error_max_cm"] < CONTACT_CM
    # Over every stance frame of every foot, not only points judged planted.
    assert report["contact_target_error_stance_mean_cm"] < CONTACT_CM
    assert report["penetration_max_cm"] < 1.0
    assert report["centroidal_vel_error_vs_target_mean_mps"] < CENTROIDAL_MEAN_MPS
    assert report["centroidal_vel_error_vs_target_max_mps"] < CENTROIDAL_MAX_MPS
    assert report["hyperextended_frames"] == 0
    assert report["unconverged_frames"] == 0
    # the swing feet lift: the contact deltas raise points well off the ground
    assert deltas.contact_points_m[..., 2].max() > 0.08


def test_deltas_file_round_trip(walk_setup, tmp_path):
    deltas = walk_setup[2]
    back = load_deltas(save_deltas(tmp_path / "d.npz", deltas))
    np.testing.assert_array_equal(back.contact_points_m, deltas.contact_points_m)
    assert back.dt_s == deltas.dt_s
    assert back.meta == deltas.meta
    phases = np.linspace(0, 2 * np.pi, 7)
    np.testing.assert_allclose(back.at(phases).centroidal_vel, deltas.at(phases).centroidal_vel)


def test_push_moves_the_pushed_point_along_the_force(walk_setup):
    walk, ref, deltas, rollout, calm = walk_setup
    push = np.zeros_like(rollout.push_force_n)
    window = slice(10, 16)
    push[window] = [0.0, 400.0, 0.0]  # sideways, 0.2 s
    points = rollout.com_pos_m.copy()
    points[:, 2] += 0.35  # chest height
    pushed = retarget(
        dataclasses.replace(rollout, push_force_n=push, push_point_m=points), walk, ref, deltas
    )
    chest = walk.character.frame_id("chest")

    def lateral_speed(q: np.ndarray) -> float:
        data = walk.character.model.createData()
        y = []
        for x in q[window]:
            pin.framesForwardKinematics(walk.character.model, data, x)
            y.append(data.oMf[chest].translation[1])
        return float(np.mean(np.diff(y)) / deltas.dt_s)

    assert lateral_speed(pushed.q) > lateral_speed(calm.q) + 0.1


def _cli_rollout(tmp_path, walk, **meta_changes):
    ref = load_reference(walk)
    roll = reference_rollout(walk, ref, 1.0, 1 / 60)
    if meta_changes:
        roll = dataclasses.replace(
            roll, meta={**roll.meta, "motion": {**roll.meta["motion"], **meta_changes}}
        )
    return save_rollout(tmp_path / "in.npz", roll)


def test_command_writes_npz_bvh_and_video_and_bvh_reads_back(walk, tmp_path):
    rollout = _cli_rollout(tmp_path, walk)
    out = tmp_path / "out" / "walk.npz"
    assert main(["retarget", str(rollout), "-o", str(out), "--video", str(tmp_path / "v.gif")]) == 0
    q, _time_s, meta = load_npz(out)
    assert q.shape == (31, walk.character.model.nq)
    assert meta["motion"]["name"] == "walk"
    assert (tmp_path / "v.gif").stat().st_size > 1000
    back = load_bvh_motion(out.with_suffix(".bvh"))
    assert back.num_frames == len(q)
    assert back.dt_s == pytest.approx(1 / 30)
    a_model, b_model = walk.character.model, back.character.model
    a_data, b_data = a_model.createData(), b_model.createData()
    for x, y in zip(q, back.q, strict=True):
        pin.forwardKinematics(a_model, a_data, x)
        pin.forwardKinematics(b_model, b_data, y)
        for j in range(1, a_model.njoints):
            k = b_model.getJointId(a_model.names[j])
            np.testing.assert_allclose(
                b_data.oMi[k].translation, a_data.oMi[j].translation, atol=1e-5
            )
            np.testing.assert_allclose(b_data.oMi[k].rotation, a_data.oMi[j].rotation, atol=1e-5)
    assert not list(out.parent.glob(".*"))  # no temporary files left


def _bad_inputs(tmp_path, walk):
    good = _cli_rollout(tmp_path, walk)
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:300])
    with np.load(good) as data:
        contents = dict(data)
    contents["meta"] = np.array(
        re.sub(r'"format_version": \d+', '"format_version": 7', str(contents["meta"]))
    )
    np.savez(tmp_path / "v7.npz", **contents)
    other_char = _cli_rollout(tmp_path / "c", walk, character="someone_else")
    other_clip = _cli_rollout(tmp_path / "k", walk, reference_key="0123456789abcdef")
    return [
        ([str(tmp_path / "v7.npz")], "format version 7"),
        ([str(cut)], "not a readable rollout file"),
        ([str(other_char)], "character 'someone_else'"),
        ([str(other_clip)], "key '0123456789abcdef'"),
        ([str(good), "--motion", "run"], "key"),
        ([str(good), "--video", str(tmp_path / "o" / "v.avi")], "must end in .mp4 or .gif"),
    ]


def test_bad_inputs_raise_clear_errors_and_leave_no_output(walk, tmp_path, capsys):
    for args, message in _bad_inputs(tmp_path, walk):
        out = tmp_path / "o" / "walk.npz"
        assert main(["retarget", *args, "-o", str(out)]) == 2, args
        assert message in capsys.readouterr().err, args
        assert not (tmp_path / "o").exists() or not list((tmp_path / "o").iterdir()), args
    run_rollout = tmp_path / "run.npz"
    assert main(["reference", "run", "-o", str(run_rollout), "--duration", "2"]) == 0
    assert main(["delta", str(run_rollout), "-o", str(tmp_path / "run_deltas.npz")]) == 0
    good = _cli_rollout(tmp_path, walk)
    out = tmp_path / "o" / "walk.npz"
    assert (
        main(["retarget", str(good), "-o", str(out), "--deltas", str(tmp_path / "run_deltas.npz")])
        == 2
    )
    assert "deltas file" in capsys.readouterr().err
    assert not list((tmp_path / "o").glob("*")) if (tmp_path / "o").exists() else True


def test_body_anchored_deltas_ignore_the_drift_from_the_clip_path(walk_setup):
    """With reference_anchor="body" the env tracks the reference at the SRB's own
    horizontal position, so eq. 6 is taken against that: a baseline drifting from the
    clip's path gives the deltas of one on it (eq. 6-8). With the world anchor the drift
    enters."""
    walk, ref, on_path, _, _ = walk_setup
    baseline = reference_rollout(walk, ref, 3 * ref.duration_s, ref.dt_s)
    drift = np.zeros((baseline.num_steps, 3))
    drift[:, :2] = np.outer(baseline.time_s, DRIFT_MPS)  # m, growing: lagging, sideways

    def drifted(anchor: str):
        config = {**baseline.env_config, "reference_anchor": anchor}
        # What the env records as its target: with the body anchor, at the SRB's own x, y.
        tracking = baseline.tracking_com_pos_m + (drift if anchor == "body" else 0.0)
        return dataclasses.replace(
            baseline,
            meta={**baseline.meta, "env": {**baseline.meta["env"], "config": config}},
            tracking_com_pos_m=tracking,
            com_pos_m=baseline.com_pos_m + drift,
            lin_vel_mps=baseline.lin_vel_mps + np.r_[DRIFT_MPS, 0.0],
            foot_pos_m=baseline.foot_pos_m + drift[:, None],
            contact_points_m=baseline.contact_points_m + drift[:, None, None],
            push_point_m=baseline.push_point_m + drift,
        )

    kwargs = {"num_bins": ref.frames_per_cycle, "fps": 1 / ref.dt_s}
    body = compute_deltas(drifted("body"), walk, ref, **kwargs)
    np.testing.assert_allclose(body.com_frame, on_path.com_frame, atol=1e-9)
    np.testing.assert_allclose(body.contact_points_m, on_path.contact_points_m, atol=1e-9)
    # eq. 8's central difference on SE(3) adds a world drift up to its second order (a
    # body turning over the two frames): within 0.02 m/s of the on-path velocities
    np.testing.assert_allclose(body.centroidal_vel, on_path.centroidal_vel, atol=0.02)
    world = compute_deltas(drifted("world"), walk, ref, **kwargs)
    assert np.abs(world.com_frame[:, :2]).max() > 0.3  # the mean drift, m
    # eq. 8 too: the drift's velocity is the SRB's own with the body anchor (above), a
    # difference from the clip's (tracked) velocity with the world anchor
    gap = np.linalg.norm(world.centroidal_vel[:, :2] - on_path.centroidal_vel[:, :2], axis=1)
    np.testing.assert_allclose(gap, np.linalg.norm(DRIFT_MPS), atol=0.01)


def test_velocity_deltas_are_time_aligned(walk):
    """On the reference itself eq. 8 is the gap between the clip's centroidal velocity
    and its SRB's at the same instant (the loop residual that the reference SRB spreads
    over the cycle): the gap the clip floor of ``mmik.quality`` measures, on the same
    grid. A backward difference against the velocity at t added half a frame's lag
    (0.092 m/s mean on this walk at 30 fps)."""
    ref = load_reference(walk)
    baseline = reference_rollout(walk, ref, 3 * ref.duration_s, 1 / 30)
    deltas = compute_deltas(baseline, walk, ref, num_bins=32, fps=30)
    gap = np.linalg.norm(deltas.centroidal_vel[:, :3], axis=1).mean()
    floor = clip_quality(walk, ref, 3 * ref.duration_s, 1 / 30)
    assert gap == pytest.approx(floor["centroidal_vel_error_vs_srb_mean_mps"], abs=0.01)
    assert gap < 0.08


def test_deltas_refuse_a_baseline_on_terrain_or_under_pushes(walk_setup):
    walk, ref, _, _, _ = walk_setup
    baseline = reference_rollout(walk, ref, 2 * ref.duration_s, ref.dt_s)
    for change, match in [
        ({"terrain": {"kind": "heightfield", "amplitude_m": 0.1}}, "flat ground"),
        ({"pushes": {"force_n": 100.0}}, "without pushes"),
    ]:
        config = {**baseline.env_config, **change}
        other = dataclasses.replace(
            baseline, meta={**baseline.meta, "env": {**baseline.meta["env"], "config": config}}
        )
        with pytest.raises(ValueError, match=match):
            compute_deltas(other, walk, ref)


@pytest.mark.skipif(__import__("os").geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_output_folder_is_refused_before_the_work(tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    assert main(["retarget", str(tmp_path / "none.npz"), "-o", str(folder / "full.npz")]) == 2
    assert "cannot create a file there" in capsys.readouterr().err


def test_delta_refuses_a_baseline_that_fell_is_short_or_leaves_bins_empty(tmp_path, capsys):
    """A baseline that fell after 0.8 cycles was accepted with "empty bins 4", and its
    deltas raised the contact error from 1.1 cm to 23 cm."""
    short = tmp_path / "short.npz"
    assert main(["reference", "walk", "-o", str(short), "--duration", "1"]) == 0
    assert main(["delta", str(short), "-o", str(tmp_path / "d.npz")]) == 2
    assert "cycles" in capsys.readouterr().err
    long = tmp_path / "long.npz"
    assert main(["reference", "walk", "-o", str(long), "--duration", "4"]) == 0
    assert main(["delta", str(long), "-o", str(tmp_path / "d.npz"), "--bins", "400"]) == 2
    assert "phase bins" in capsys.readouterr().err
    roll = load_rollout(long)
    com = roll.com_pos_m.copy()
    com[-40:, 2] = 0.15  # lying on the ground at the end
    fell = tmp_path / "fell.npz"
    save_rollout(fell, dataclasses.replace(roll, com_pos_m=com))
    assert main(["delta", str(fell), "-o", str(tmp_path / "d.npz")]) == 2
    assert "fell" in capsys.readouterr().err
    assert not (tmp_path / "d.npz").exists()
