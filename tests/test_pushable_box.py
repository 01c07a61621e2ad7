"""The pushable box (srb_env.objects): its friction, the hands' and chest's contact, the
exchange of momentum with the SRB, and the env keyword's errors."""

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest

from srb_env.objects import BoxSpec, BoxState, advance_box, hand_contact, obstacle_spec
from srb_env.objects.pushable_box import HAND_SPREAD_M
from srb_env.rollout_file import load_rollout
from srb_env.sim.config import SimConfig
from srb_env.wrappers.rollout_recorder import RolloutRecorder

G = 9.81
DT = 1 / 120
SPEC = BoxSpec(mass_kg=20.0, friction_mu=0.5)


def _box(vel=(0.0, 0.0)) -> BoxState:
    return BoxState(np.array([1.0, 0.0]), np.array(vel, dtype=float), np.array([1.0, 0.0]))


def test_a_push_below_static_friction_leaves_the_box_exactly_at_rest():
    box = _box()
    below = 0.99 * SPEC.friction_mu * SPEC.mass_kg * G
    for _ in range(120):
        box = advance_box(SPEC, box, np.array([below, 0.0, 0.0]), G, DT)
    np.testing.assert_array_equal(box.center_xy_m, [1.0, 0.0])
    np.testing.assert_array_equal(box.vel_xy_mps, [0.0, 0.0])


def test_a_push_above_friction_accelerates_by_the_net_force():
    box = _box(vel=(0.5, 0.0))
    force = 200.0
    box = advance_box(SPEC, box, np.array([force, 0.0, 0.0]), G, DT)
    expected = 0.5 + DT * (force - SPEC.friction_mu * SPEC.mass_kg * G) / SPEC.mass_kg
    assert box.vel_xy_mps[0] == pytest.approx(expected, rel=1e-12)


def test_a_sliding_box_stops_where_coulomb_friction_says():
    v0 = 1.2
    box, steps = _box(vel=(v0, 0.0)), 0
    while box.vel_xy_mps.any():
        box = advance_box(SPEC, box, np.zeros(3), G, DT)
        steps += 1
    decel = SPEC.friction_mu * G
    assert steps == math.ceil(v0 / (decel * DT))
    # Semi-implicit Euler: within one step's travel of v^2 / (2 mu g).
    assert box.center_xy_m[0] - 1.0 == pytest.approx(v0**2 / (2 * decel), abs=v0 * DT)


def _contact(spec: BoxSpec, com_x: float, vel_x: float = 0.0, yaw: float = 0.0):
    rot = np.array(
        [[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]]
    )
    com = np.array([com_x, 0.0, 0.9])
    return com, hand_contact(spec, _box(), com, rot, (np.array([vel_x, 0, 0]), np.zeros(3)), 0.0)


def test_no_force_before_the_hands_reach_the_face():
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    _, touch = _contact(SPEC, near_face - SPEC.reach_m - 0.01, vel_x=1.0)
    assert not touch.hands_on_box
    assert not touch.force_on_box_n.any()
    assert not touch.wrench_on_body.any()


def test_the_arms_push_as_a_capped_spring_damper_and_the_body_feels_the_opposite():
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    compression, speed = 0.05, 0.2
    com, touch = _contact(SPEC, near_face - SPEC.reach_m + compression, vel_x=speed)
    expected = SPEC.arm_stiffness_npm * compression + SPEC.arm_damping_nspm * speed
    assert touch.hands_on_box
    np.testing.assert_allclose(touch.force_on_box_n, [expected, 0, 0], atol=1e-9)
    np.testing.assert_allclose(touch.wrench_on_body[:3], -touch.force_on_box_n, atol=1e-12)
    # The torque is that of the opposite force at the hands, which rest on the face.
    assert touch.hand_point_m[0] == pytest.approx(near_face)
    lever = touch.hand_point_m - com
    np.testing.assert_allclose(
        touch.wrench_on_body[3:], np.cross(lever, -touch.force_on_box_n), atol=1e-9
    )
    # Deep compression: the arms' force stops at max_push_n.
    _, deep = _contact(SPEC, near_face - SPEC.reach_m + 0.4, vel_x=1.0)
    assert deep.force_on_box_n[0] == pytest.approx(SPEC.max_push_n)


def _assert_pushes_at_the_hands(touch, com: np.ndarray, reaches: bool) -> None:
    """The hands push, the body feeling the opposite force at the hands' point, or they
    touch nothing."""
    assert touch.hands_on_box == reaches
    if reaches:
        np.testing.assert_allclose(
            touch.wrench_on_body[3:],
            np.cross(touch.hand_point_m - com, -touch.force_on_box_n),
            atol=1e-9,
        )
    else:
        assert not touch.force_on_box_n.any()


def test_the_arms_aim_at_the_face_within_their_reach_above_or_below_it():
    """Hands whose rest point lies above the top edge (a body leaning back) push the face
    at its top while that is within ``hand_aim_m``; further up they miss it."""
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    com_x = near_face - SPEC.reach_m + 0.05
    rest_z = 0.9 + SPEC.hand_height_m  # _contact's COM height plus the hands' height
    for top_below_hands, reaches in ((0.1, True), (SPEC.hand_aim_m + 0.05, False)):
        low = dataclasses.replace(SPEC, size_m=(*SPEC.size_m[:2], rest_z - top_below_hands))
        com, touch = _contact(low, com_x)
        _assert_pushes_at_the_hands(touch, com, reaches)
        if reaches:
            assert touch.hand_point_m[2] == pytest.approx(low.size_m[2])


def test_one_hand_on_the_face_pushes_at_its_edge():
    """The hands are ``HAND_SPREAD_M`` either side of their centre: with the centre beside
    the face but one hand on it they push, at the face's edge; further out they miss."""
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    half_width = 0.5 * SPEC.size_m[1]
    for beyond, reaches in ((HAND_SPREAD_M - 0.03, True), (HAND_SPREAD_M + 0.03, False)):
        com = np.array([near_face - SPEC.reach_m + 0.05, half_width + beyond, 0.9])
        touch = hand_contact(SPEC, _box(), com, np.eye(3), (np.zeros(3), np.zeros(3)), 0.0)
        _assert_pushes_at_the_hands(touch, com, reaches)
        if reaches:
            assert touch.hand_point_m[1] == pytest.approx(half_width)


def test_the_chest_is_pushed_out_through_the_face_it_came_by():
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    _, chest = _contact(SPEC, near_face - SPEC.torso_depth_m + 0.01)
    assert chest.penetration_m == pytest.approx(0.01)
    np.testing.assert_allclose(chest.force_on_box_n, [SPEC.torso_stiffness_npm * 0.01, 0, 0])
    # A chest that came in by the side face leaves by it: the box is pushed sideways.
    box = _box()
    side = np.array([1.0, -0.5 * SPEC.size_m[1] + 0.02, 0.9]) - [SPEC.torso_depth_m, 0, 0]
    touch = hand_contact(SPEC, box, side, np.eye(3), (np.zeros(3), np.zeros(3)), 0.0)
    assert touch.penetration_m == pytest.approx(0.02)
    assert touch.force_on_box_n[1] == pytest.approx(SPEC.torso_stiffness_npm * 0.02)
    assert touch.force_on_box_n[0] == 0.0


def test_a_body_beside_the_box_does_not_touch_it():
    near_face = 1.0 - 0.5 * SPEC.size_m[0]
    _, touch = _contact(SPEC, near_face - SPEC.reach_m + 0.05, yaw=math.radians(80))
    assert not touch.hands_on_box
    assert not touch.force_on_box_n.any()


@pytest.mark.parametrize(
    ("values", "match"),
    [
        ({"kind": "box", "mass_kg": -1.0}, "mass_kg"),
        ({"kind": "box", "size_m": [0.5, 0.0, 1.0]}, "size_m"),
        ({"kind": "box", "friction_mu": float("nan")}, "friction_mu"),
        ({"kind": "box", "colour": "red"}, "colour"),
        ({"kind": "sphere"}, "kind"),
        ({"kind": "box", "torso_depth_m": 0.6}, "torso_depth_m"),
    ],
)
def test_bad_box_values_are_refused_by_name(values, match):
    with pytest.raises(ValueError, match=match):
        obstacle_spec(values)
    with pytest.raises(ValueError, match=match):
        gym.make("SRBTrack-Walk-v0", obstacles=[values])


def test_a_box_inside_the_character_at_the_reset_is_refused():
    env = gym.make("SRBTrack-Walk-v0", obstacles=[{"kind": "box", "distance_m": 0.05}])
    with pytest.raises(ValueError, match=r"obstacles\[0\].*inside the character"):
        env.reset(seed=0)


def test_the_obstacles_setting_round_trips_through_the_config():
    config = SimConfig(obstacles=[{"kind": "box", "mass_kg": 12.0, "size_m": (0.4, 0.5, 1.0)}])
    assert SimConfig(**config.to_dict()) == config
    env = gym.make("SRBTrack-Walk-v0", obstacles=[{"kind": "box", "mass_kg": 12.0}])
    assert type(env)(**env.config()).sim_config == env.sim_config


def _walk_into_the_box(tmp_path, seconds: float):
    from trainers.policy import Policy

    policy = Policy.load("walk")
    env = RolloutRecorder(
        gym.make("SRBTrack-Walk-v0", episode_s=10.0, obstacles=[{"kind": "box", "mass_kg": 10.0}]),
        "walk",
    )
    obs, _ = env.reset(seed=1)
    for _ in range(round(seconds * 60)):
        obs, _, terminated, truncated, _ = env.step(policy(obs, env.action_space.shape[0]))
        if terminated or truncated:
            break
    return load_rollout(env.save(tmp_path / "box.npz"))


def test_the_walk_pushes_a_box_and_the_rollout_records_it(tmp_path):
    rollout = _walk_into_the_box(tmp_path, 4.0)
    assert rollout.num_steps == 240  # it did not fall
    assert rollout.box_center_m.shape == (240, 1, 3)
    assert rollout.hands_on_box[:, 0].mean() > 0.3
    moved = rollout.box_center_m[-1, 0, :2] - rollout.box_center_m[0, 0, :2]
    assert moved[0] > 1.0  # pushed along the walk
    assert rollout.box_penetration_m.max() < 0.01
    # The force on the box and the hands' reaction are horizontal and point forward.
    pushed = rollout.hands_on_box[:, 0]
    assert np.all(rollout.box_force_n[pushed, 0, 0] > 0)
    assert not rollout.box_force_n[..., 2].any()


def test_mmik_puts_the_hands_on_the_box_face(tmp_path):
    import pinocchio as pin

    from mmik.deltas import load_deltas
    from mmik.retarget import retarget
    from mmik.solver import hand_frame_ids
    from srb_env.locations import policies_dir
    from srb_env.motion import load_motion
    from srb_env.reference import load_reference

    rollout = _walk_into_the_box(tmp_path, 3.0)
    motion = load_motion("walk")
    result = retarget(
        rollout,
        motion,
        load_reference(motion),
        load_deltas(policies_dir() / "walk" / "deltas.npz"),
    )
    model = motion.character.model
    data = model.createData()
    hands = hand_frame_ids(model)
    on = result.targets.hands_on_box
    assert on.sum() > 20
    errors = []
    for t in np.flatnonzero(on):
        pin.framesForwardKinematics(model, data, result.q[t])
        for fid, target in zip(hands, result.targets.hand_points_m[t], strict=True):
            errors.append(np.linalg.norm(data.oMf[fid].translation - target))
    assert np.median(errors) < 0.05
