"""MMIK's quality figures on synthetic motion with known answers, and the clip floor."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from mmik.body_shapes import body_shapes
from mmik.cli import main
from mmik.ground import flat_ground
from mmik.limits import hyperextended_frames, limits_from_clip
from mmik.quality import (
    central_velocities,
    clip_quality,
    jerk_rms,
    motion_quality,
    penetration_depths_m,
    push_response,
    stance_sliding_mps,
)
from srb_env.reference import load_reference


def _cubic_motion(model: pin.Model, q0: np.ndarray, fps: float, seconds: float):
    """Poses whose joint coordinates (hinges) and root height are cubics a t^3 in time."""
    t = np.arange(round(seconds * fps) + 1) / fps
    q = np.repeat(q0[None], len(t), axis=0)
    knee = model.joints[model.getJointId("right_knee")].idx_q
    q[:, knee] = 0.3 + 0.5 * t**3  # rad: jerk 3 rad/s^3
    q[:, 0] = 0.2 * t**3  # m: root jerk 1.2 m/s^3
    return q


def test_jerk_of_a_cubic_is_its_third_derivative_at_any_frame_rate(walk):
    model = walk.character.model
    q0 = walk.q[0]
    nrot = model.nv - 3  # rotational coordinates, the root's orientation included
    for fps in (30.0, 60.0, 120.0):
        joint, root = jerk_rms(model, _cubic_motion(model, q0, fps, 2.0), 1.0 / fps)
        assert joint == pytest.approx(3.0 / np.sqrt(nrot), rel=1e-6), fps
        assert root == pytest.approx(1.2, rel=1e-6), fps


def test_jerk_does_not_flatter_a_jittering_motion(walk):
    """Frame-to-frame noise of 0.01 rad shows as jerk; more noise, more jerk."""
    model = walk.character.model
    q = _cubic_motion(model, walk.q[0], 30.0, 2.0)
    rng = np.random.default_rng(0)
    calm = jerk_rms(model, q, 1 / 30)[0]
    shaky = q.copy()
    shaky[:, 7:] += rng.normal(0.0, 0.01, shaky[:, 7:].shape)
    for x in shaky:
        x[3:7] /= np.linalg.norm(x[3:7])
    assert jerk_rms(model, shaky, 1 / 30)[0] > 50 * calm


def test_central_velocity_has_no_lag(walk):
    """A root moving at a = 2 m/s^2: the velocity at frame t is a t exactly (a backward
    difference would be a dt / 2 short)."""
    model = walk.character.model
    fps = 30.0
    t = np.arange(31) / fps
    q = np.repeat(walk.q[:1], len(t), axis=0)
    q[:, 3:7] = [0.0, 0.0, 0.0, 1.0]  # identity root rotation: local = world axes
    q[:, 0] = 0.5 * 2.0 * t**2
    v = central_velocities(model, q, 1 / fps)
    np.testing.assert_allclose(v[:, 0], 2.0 * t[1:-1], atol=1e-9)


def test_sliding_of_a_foot_at_known_speed():
    """Points moving at 0.3 m/s during stance, still during swing: every stance point
    counts; sliding at the stance's edges (where swing motion would enter) does not."""
    n, dt = 40, 1 / 30
    points = np.zeros((n, 2, 2, 3))
    t = np.arange(n) * dt
    points[:, 0, :, 0] = 0.3 * t[:, None]  # left foot slides along x
    points[:, 1, :, 1] = 5.0 * t[:, None] ** 2  # right foot swings fast
    stance = np.zeros((n, 2), dtype=bool)
    stance[5:30, 0] = True
    slide = stance_sliding_mps(points, stance, dt)
    assert slide.size == 2 * (25 - 2)  # two points, stance frames with both neighbours
    np.testing.assert_allclose(slide, 0.3, rtol=1e-9)


def test_penetration_counts_every_body(walk):
    """A pose lowered until its hands are under the ground: the feet alone would not tell."""
    model = walk.character.model
    shapes = body_shapes(walk.character)
    assert {s.body for s in shapes} >= {"chest", "neck", "left_elbow", "right_ankle"}
    q = walk.q[:1].copy()
    data = model.createData()
    pin.forwardKinematics(model, data, q[0])
    lowest_joint = min(data.oMi[j].translation[2] for j in range(1, model.njoints))
    q[0, 2] -= lowest_joint  # the lowest joint on the ground: shapes around it go under
    depth = penetration_depths_m(model, shapes, q, flat_ground)
    assert depth[0] > 0.02
    q[0, 2] += 1.0
    assert penetration_depths_m(model, shapes, q, flat_ground)[0] == 0.0


def test_hyperextension_frames_are_counted(walk):
    model = walk.character.model
    limits = limits_from_clip(model, walk.q)
    knee = model.joints[model.getJointId("left_knee")].idx_q
    elbow = model.joints[model.getJointId("right_elbow")].idx_q
    q = np.repeat(walk.q[:1], 6, axis=0)
    q[1, knee] = -0.2  # knee bent backwards
    q[3, elbow] = 0.3  # elbow bent backwards (DeepMimic elbows bend to negative angles)
    q[4, knee] = 2.5  # deeply bent: allowed
    np.testing.assert_array_equal(hyperextended_frames(limits, q), [0, 1, 0, 1, 0, 0])


def test_push_response_counts_pushes_along_the_force(walk):
    model = walk.character.model
    n = 12
    q = np.repeat(walk.q[:1], n, axis=0)
    q[:, 3:7] = [0.0, 0.0, 0.0, 1.0]  # root axes = world axes
    force = np.zeros((n, 3))
    force[2:5] = [0.0, 200.0, 0.0]
    force[7:10] = [0.0, -200.0, 0.0]
    data = model.createData()
    pin.framesForwardKinematics(model, data, q[0])
    head = data.oMf[model.getFrameId("neck")].translation
    point = np.repeat(head[None], n, axis=0)
    neck = model.joints[model.getJointId("chest")].idx_q
    for t in range(2, 5):  # the chest leans to +y (the first push's way), stays there
        q[t:, neck : neck + 4] = pin.Quaternion(
            pin.exp3(np.array([-0.05 * (t - 1), 0, 0]))
        ).coeffs()
    assert push_response(model, q, force, point) == (2, 1)


def test_clip_floor_is_sound(walk):
    """The clip scored as MMIK's output: on the ground, knees never backwards, its
    velocity close to its own SRB's (the lag-free difference)."""
    ref = load_reference(walk)
    report = clip_quality(walk, ref, 3.0, 1 / 30)
    assert report["hyperextended_frames"] == 0
    assert report["penetration_max_cm"] < 1.0
    assert report["centroidal_vel_error_vs_srb_mean_mps"] < 0.1
    assert 3.0 < report["stance_sliding_mean_cmps"] < 30.0
    assert report["frames"] == 91


def test_motion_quality_rejects_mismatched_inputs(walk):
    limits = limits_from_clip(walk.character.model, walk.q)
    q = walk.q[:10]
    with pytest.raises(ValueError, match="must have 10 rows"):
        motion_quality(
            walk.character, q, 1 / 30, np.ones((9, 2), bool), np.zeros((10, 6)), flat_ground, limits
        )
    with pytest.raises(ValueError, match="at least 4 frames"):
        motion_quality(
            walk.character,
            q[:3],
            1 / 30,
            np.ones((3, 2), bool),
            np.zeros((3, 6)),
            flat_ground,
            limits,
        )


def test_quality_command_scores_the_clip(tmp_path, capsys):
    out = tmp_path / "floor.json"
    assert main(["quality", "--reference", "walk", "--seconds", "2", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["clip"] == "walk"
    assert report["frames"] == 61
    assert json.loads(capsys.readouterr().out)["frames"] == 61
    assert main(["quality"]) == 2
    assert "give a rollout or --reference" in capsys.readouterr().err


def test_a_figure_with_nothing_to_measure_is_an_error_not_nan(walk):
    """Feet never in stance leave the sliding figures nothing to measure: they were NaN in
    the JSON report; now the error names the figure."""
    limits = limits_from_clip(walk.character.model, walk.q)
    n = len(walk.q)
    with pytest.raises(ValueError, match="stance_sliding_mean_cmps: nothing to measure"):
        motion_quality(
            walk.character,
            walk.q,
            1 / 30,
            np.zeros((n, 2), bool),
            np.zeros((n, 6)),
            flat_ground,
            limits,
        )
