"""MMIK's eq. 9 solve (limits, convergence, push), its contact targets (no snap at lift-off,
a swing under way at the start), BVH export options and the shaded render."""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np
import pinocchio as pin
import pytest

import mmik.solver as solver_module
from mmik.body_shapes import body_shapes, lowest_points
from mmik.deltas import compute_deltas
from mmik.frames import contact_point_positions
from mmik.limits import limits_from_clip, project
from mmik.output import result_motion
from mmik.quality import stance_sliding_mps
from mmik.reference_rollout import reference_rollout
from mmik.retarget import retarget
from mmik.solver import FrameTargets, MMIKSolver, MMIKWeights, SolverParams
from mmik.targets import contact_targets, swing_points
from srb_env.motion import load_bvh_motion, write_bvh
from srb_env.reference import load_reference
from srb_env.spatial import yaw_matrix


@pytest.fixture(scope="module")
def setup(walk):
    ref = load_reference(walk)
    dt = 1 / 30
    baseline = reference_rollout(walk, ref, 3 * ref.duration_s, dt)
    deltas = compute_deltas(baseline, walk, ref, num_bins=32, fps=30)
    rollout = reference_rollout(walk, ref, 1.5 * ref.duration_s, dt)
    return walk, ref, deltas, rollout


def _shifted_stance(rollout, foot: int, frames: slice, shift_m: np.ndarray):
    """The rollout with one foot's SRB points moved (a policy that puts the foot elsewhere)."""
    points = rollout.contact_points_m.copy()
    feet = rollout.foot_pos_m.copy()
    points[frames, foot] += shift_m
    feet[frames, foot] += shift_m
    return dataclasses.replace(rollout, contact_points_m=points, foot_pos_m=feet)


def test_limits_hold_where_the_targets_ask_for_a_knee_bent_backwards(setup):
    """Stance feet 25 cm ahead of the reference's: without limits the knee would hyperextend."""
    walk, ref, deltas, rollout = setup
    far = _shifted_stance(rollout, 0, slice(None), np.array([0.25, 0.0, 0.0]))
    result = retarget(far, walk, ref, deltas)
    limits = limits_from_clip(walk.character.model, walk.q)
    for h in limits.hinges:
        angle = result.q[:, h.idx_q]
        assert (angle >= h.lower_rad - 1e-9).all()
        assert (angle <= h.upper_rad + 1e-9).all()
    for c in limits.cones:
        for x in result.q:
            rot = pin.Quaternion(x[c.idx_q : c.idx_q + 4]).toRotationMatrix()
            assert np.linalg.norm(pin.log3(c.mean_rot.T @ rot)) <= c.half_angle_rad + 1e-6
    np.testing.assert_allclose(project(limits, result.q[5]), result.q[5], atol=1e-12)


def test_every_frame_converges_and_a_cut_off_solve_says_so(setup):
    walk, ref, deltas, rollout = setup
    result = retarget(rollout, walk, ref, deltas)
    assert result.converged.all()
    with pytest.warns(UserWarning, match="did not converge"):
        cut = retarget(rollout, walk, ref, deltas, params=SolverParams(max_iterations=1))
    assert not cut.converged.all()
    assert cut.iterations.max() == 1


def test_stance_feet_hold_their_points_against_the_momentum_terms(setup):
    """Stance feet 15 cm sideways of the reference's: the momentum-mapped pose pulls the
    body back towards x_bar; weighted as stance, the feet stay on the SRB's points, and
    their slip relative to the points (the sliding MMIK adds to the targets') shrinks."""
    walk, ref, deltas, rollout = setup
    wide = _shifted_stance(rollout, 0, slice(None), np.array([0.0, 0.15, 0.0]))
    light = retarget(wide, walk, ref, deltas, weights=MMIKWeights(stance=1.0))
    held = retarget(wide, walk, ref, deltas)  # the default stance weight
    assert MMIKWeights().stance > 1.0

    def stance_figures(result):
        off = contact_point_positions(walk.character, result.q) - result.targets.contact_points_m
        slip = stance_sliding_mps(off, result.rollout.contact, result.dt_s)
        return np.linalg.norm(off, axis=-1)[result.rollout.contact].mean(), slip.mean()

    (err_light, slip_light), (err_held, slip_held) = stance_figures(light), stance_figures(held)
    assert err_held < 0.6 * err_light
    assert slip_held < 0.6 * slip_light
    assert held.converged.all()


def test_the_velocity_term_weighs_its_linear_and_angular_rows_apart(setup):
    """A 5 rad/s yaw added to one frame's angular target: with the angular rows at zero
    weight the pose is unchanged, with the default weight it turns towards it."""
    walk, ref, deltas, rollout = setup
    result = retarget(rollout, walk, ref, deltas)
    tg, t = result.targets, 10
    limits = limits_from_clip(walk.character.model, walk.q)

    def solve(weights: MMIKWeights, yaw_radps: float) -> np.ndarray:
        want = tg.step_centroidal_vel[t] + [0.0, 0.0, 0.0, 0.0, 0.0, yaw_radps]
        frame = FrameTargets(
            tg.pose[t],
            tg.pose_vel[t],
            tg.contact_points_m[t],
            want,
            np.zeros(3),
            None,
            result.rollout.contact[t],
        )
        solver = MMIKSolver(walk.character, limits, weights=weights)
        return solver.solve(result.q[t], frame, result.q[t - 1], result.dt_s)[0]

    linear_only = MMIKWeights(centroidal_angular_velocity=0.0)
    np.testing.assert_allclose(solve(linear_only, 5.0), solve(linear_only, 0.0), atol=1e-12)
    model = walk.character.model
    turned = pin.difference(model, solve(MMIKWeights(), 0.0), solve(MMIKWeights(), 5.0))
    assert np.abs(turned).max() > 1e-3


def test_the_velocity_term_meets_the_step_s_mean_target(setup):
    """Eq. 9's backward difference is a velocity over the step from t - 1 to t: the target
    it meets is the mean of the two frames' (time-aligned), row 0 frame 0's."""
    walk, ref, deltas, rollout = setup
    result = retarget(rollout, walk, ref, deltas)
    tg = result.targets
    np.testing.assert_allclose(
        tg.step_centroidal_vel[1:], 0.5 * (tg.centroidal_vel[1:] + tg.centroidal_vel[:-1])
    )
    np.testing.assert_array_equal(tg.step_centroidal_vel[0], tg.centroidal_vel[0])


def test_push_moves_the_pushed_point_ahead_of_the_com(setup):
    """A 200 N push at the head, sideways: relative to the COM the head moves along it."""
    walk, ref, deltas, rollout = setup
    model = walk.character.model
    calm = retarget(rollout, walk, ref, deltas)
    data = model.createData()
    head = model.getFrameId("neck")
    window = slice(8, 14)
    points = np.empty_like(rollout.push_point_m)
    for t, x in enumerate(calm.q):
        pin.framesForwardKinematics(model, data, x)
        points[t] = data.oMf[head].translation
    force = np.zeros_like(rollout.push_force_n)
    force[window] = yaw_matrix(0.0) @ [0.0, 200.0, 0.0]
    pushed = retarget(
        dataclasses.replace(rollout, push_force_n=force, push_point_m=points), walk, ref, deltas
    )

    def head_from_com(q: np.ndarray) -> np.ndarray:
        out = []
        for x in q:
            pin.framesForwardKinematics(model, data, x)
            out.append(data.oMf[head].translation - pin.centerOfMass(model, data, x))
        return np.array(out)

    moved = head_from_com(pushed.q[window]) - head_from_com(calm.q[window])
    assert moved[-1, 1] > 0.02  # m along the push, relative to the COM
    assert pushed.converged.all()


def test_swing_targets_do_not_follow_the_srb_landing_snap(setup):
    """The SRB foot jumps 30 cm to its landing spot at lift-off; the swing target moves
    from where the foot lifted off and reaches the landing spot at touchdown, smoothly."""
    walk, ref, _deltas, rollout = setup
    from mmik.fullbody_reference import FullBodyReference

    pose = FullBodyReference(walk, ref).poses(rollout.reference_time_s)
    ref_points = contact_point_positions(walk.character, pose)
    contact = rollout.contact[:, 0]
    lift = int(np.flatnonzero(contact[:-1] & ~contact[1:])[0]) + 1
    land = lift + int(np.flatnonzero(contact[lift:])[0])
    snapped = rollout.contact_points_m.copy()
    snapped[lift:land, 0] = rollout.contact_points_m[land, 0]  # the SRB's snap
    snapped[land:, 0] += [0.1, 0.0, 0.0]  # and a landing 10 cm further than the clip's
    roll = dataclasses.replace(rollout, contact_points_m=snapped)
    targets = contact_targets(roll, ref_points)
    steps = np.linalg.norm(np.diff(targets[lift - 2 : land + 2, 0], axis=0), axis=-1)
    snap = np.linalg.norm(snapped[lift, 0] - snapped[lift - 1, 0], axis=-1).max()
    assert snap > 0.2
    assert steps.max() < 0.5 * snap
    np.testing.assert_allclose(targets[land, 0, :, :2], snapped[land, 0, :, :2], atol=0.02)


def test_a_swing_under_way_at_the_first_frame_starts_at_the_reference_foot():
    """No stance before: the swing starts where x_bar has the foot and ends on the SRB's."""
    ref_points = np.zeros((7, 2, 3))
    ref_points[:, :, 0] = np.linspace(0.0, 0.6, 7)[:, None]  # moves forward 0.6 m
    ref_points[:, 0, 0] += 0.2  # toe ahead of heel
    ref_points[1:-1, :, 2] = 0.05  # and lifted
    start, end = ref_points[0], ref_points[-1] + [0.2, 0.0, 0.0]
    out = swing_points(start, end, ref_points, np.linspace(0.2, 0.8, 5))
    np.testing.assert_allclose(out[0, :, 0], ref_points[1, :, 0] + 0.2 * 1 / 6, atol=1e-9)
    assert (np.diff(out[:, 0, 0]) > 0).all()
    assert np.allclose(out[:, :, 2], 0.05)


def test_bvh_units_and_forward_axis_survive_reimport(walk, tmp_path):
    """Centimetres and a +z forward axis: read back, the same poses (turned by the yaw)."""
    short = dataclasses.replace(walk, q=walk.q[::6].copy(), loop=False)
    path = write_bvh(tmp_path / "cm.bvh", short, units_per_m=100.0, forward="+z")
    text = path.read_text()
    chest_up_cm = float(text.split("OFFSET")[2].split()[1])  # the file's y is the world's z
    assert chest_up_cm == pytest.approx(
        100 * walk.character.model.jointPlacements[2].translation[2], abs=1e-6
    )
    back = load_bvh_motion(path, scale=0.01)
    turn = pin.SE3(yaw_matrix(-np.pi / 2), np.zeros(3))  # world +x -> file +z = world -y
    a_model, b_model = walk.character.model, back.character.model
    a_data, b_data = a_model.createData(), b_model.createData()
    for x, y in zip(short.q, back.q, strict=True):
        pin.forwardKinematics(a_model, a_data, x)
        pin.forwardKinematics(b_model, b_data, y)
        for j in range(1, a_model.njoints):
            k = b_model.getJointId(a_model.names[j])
            want = turn * a_data.oMi[j]
            np.testing.assert_allclose(b_data.oMi[k].translation, want.translation, atol=1e-6)
            np.testing.assert_allclose(b_data.oMi[k].rotation, want.rotation, atol=1e-6)
    with pytest.raises(ValueError, match="forward"):
        write_bvh(tmp_path / "bad.bvh", short, forward="y")


@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="mujoco not installed")
def test_shaded_render_draws_the_body_on_the_terrain(setup, tmp_path):
    walk, ref, deltas, rollout = setup
    from mmik.render import make_renderer
    from mmik.shaded import ShadedRenderer

    hilly = dataclasses.replace(
        rollout,
        meta={
            **rollout.meta,
            "env": {
                **rollout.meta["env"],
                "config": {
                    **rollout.env_config,
                    "terrain": {"kind": "slope", "angle_deg": 5.0},
                },
            },
        },
    )
    result = retarget(hilly, walk, ref, deltas)
    try:
        renderer = make_renderer(walk, ref, result, reference=True)
    except RuntimeError as err:  # pragma: no cover - a machine without GL
        pytest.skip(str(err))
    if not isinstance(renderer, ShadedRenderer):
        pytest.skip("no GL context on this machine (stick figure drawn instead)")
    image = renderer.draw(3)
    assert image.shape == (480, 640, 3)
    assert image.dtype == np.uint8
    rgb = image.astype(int)
    blue = (rgb[..., 2] > rgb[..., 0] + 60).mean()  # the body's blue; sky and ground are not
    assert 0.005 < blue < 0.3
    assert renderer.filmstrip([0, 5]).shape == (480, 1280, 3)
    full = result_motion(result, walk.character, "x", "x")
    assert full.num_frames == renderer.num_frames


def test_every_body_stays_above_the_ground_not_only_the_feet(walk, monkeypatch):
    """An 8 cm block in the left shin of the clip's first pose (feet on the floor): the
    ground term moves the shin out of it; with the term on the feet only (how it was),
    the shin stays in."""
    model = walk.character.model
    data = model.createData()
    pose = walk.q[0]
    pin.forwardKinematics(model, data, pose)
    shin = next(s for s in body_shapes(walk.character) if s.body == "left_knee")
    lowest = lowest_points((shin,), data)
    block_xy = lowest[np.argmin(lowest[:, 2]), :2]
    block_z = float(lowest[:, 2].min()) + 0.08

    def ground(xy: np.ndarray) -> np.ndarray:
        return np.where(np.linalg.norm(xy - block_xy, axis=1) < 0.06, block_z, 0.0)

    targets = FrameTargets(
        pose,
        np.zeros(model.nv),
        contact_point_positions(walk.character, pose[None])[0],
        np.zeros(6),
        np.zeros(3),
        None,
        np.ones(2, dtype=bool),
    )
    limits = limits_from_clip(model, walk.q)

    def shin_depth_cm() -> float:
        solver = MMIKSolver(walk.character, limits, ground)
        x, _, converged = solver.solve(pose, targets, None, 1 / 30)
        assert converged
        pin.forwardKinematics(model, data, x)
        points = lowest_points((shin,), data)
        return 100 * float(np.max(ground(points[:, :2]) - points[:, 2]))

    assert shin_depth_cm() < 1.0
    monkeypatch.setattr(solver_module, "GROUND_ACTIVE_M", -np.inf)  # the feet only
    assert shin_depth_cm() > 5.0


def test_point_jacobians_from_data_j_equal_pinocchio_frame_jacobians(walk):
    """eq. 9's contact and ground rows read every point's Jacobian off ``data.J`` in one
    product (``point_map``, ``support_mask``): it must be pinocchio's own
    LOCAL_WORLD_ALIGNED frame Jacobian, for every frame of the character at a random pose."""
    model = walk.character.model
    data = model.createData()
    rng = np.random.default_rng(3)
    q = pin.integrate(model, pin.neutral(model), 0.7 * rng.standard_normal(model.nv))
    pin.computeJointJacobians(model, data, q)
    jac_map, support = solver_module.point_map(data.J), solver_module.support_mask(model)
    for fid in range(1, len(model.frames)):
        frame = model.frames[fid]
        point = (data.oMi[frame.parentJoint] * frame.placement).translation
        ours = (np.append(point, 1.0) @ jac_map).reshape(3, model.nv) * support[frame.parentJoint]
        theirs = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(ours, theirs[:3], atol=1e-12, err_msg=frame.name)
