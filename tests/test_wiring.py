"""The env's wiring: what the policy sees and is paid equals an independent computation
from the simulation's snapshot (plain numpy and scipy, none of the compiled kernels), so
a swapped argument or field anywhere between the simulation and the task fails here.
Settings change between episodes through reset options, also through a vector env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from stable_baselines3.common.vec_env import DummyVecEnv

import srb_env  # noqa: F401  (registers the ids)
from srb_env.task.observation import AHEAD_DISTANCES_M, OBS_NAMES
from srb_env.task.reward import RewardWeights


def _yaw(rot: np.ndarray) -> float:
    return math.atan2(rot[1, 0], rot[0, 0])


def _to_heading(yaw: float, vec: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("z", -yaw).apply(vec)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def expected_observation(snap, terrain, target_heading: float) -> np.ndarray:
    """The observation of docs/environment.md, from the snapshot and the target heading."""
    yaw = _yaw(snap.rot)
    ground = terrain.height_m(snap.com_pos_m[:2])
    quat = Rotation.from_matrix(Rotation.from_euler("z", -yaw).as_matrix() @ snap.rot).as_quat()
    quat *= np.sign(quat[3]) or 1.0
    feet = []
    for j in range(2):
        rel = _to_heading(yaw, np.append(snap.foot_pos_m[j, :2] - snap.com_pos_m[:2], 0.0))
        vel = _to_heading(yaw, np.append(snap.foot_vel_mps[j], 0.0))
        feet += [rel[0], rel[1], snap.foot_pos_m[j, 2] - snap.com_pos_m[2], vel[0], vel[1]]
        feet.append(_wrap(snap.foot_yaw_rad[j] - yaw))
    target = target_heading - yaw
    ahead = [
        terrain.height_m(snap.com_pos_m[:2] + d * np.array([math.cos(yaw), math.sin(yaw)])) - ground
        for d in AHEAD_DISTANCES_M
    ]
    return np.concatenate(
        [
            [snap.com_pos_m[2] - ground],
            quat,
            _to_heading(yaw, snap.lin_vel_mps),
            _to_heading(yaw, snap.ang_vel_radps),
            feet,
            [math.cos(snap.phase_rad), math.sin(snap.phase_rad)],
            [math.cos(target), math.sin(target)],
            ahead,
        ]
    )


def _points_xy(foot_xy: np.ndarray, foot_yaw: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return np.stack(
        [
            foot_xy[j] + Rotation.from_euler("z", foot_yaw[j]).apply(offsets[j])[:, :2]
            for j in (0, 1)
        ]
    )


def expected_reward_terms(
    snap, offsets: np.ndarray, w: RewardWeights, target_heading: float
) -> dict[str, float]:
    """The reward of docs/environment.md, from the snapshot and the target heading."""
    now = snap.reference
    e_rot = float(np.sum(Rotation.from_matrix(now.rot.T @ snap.rot).as_rotvec() ** 2))
    com_error = snap.com_pos_m - snap.tracking_com_pos_m
    e_com = float(com_error @ com_error)
    sim_pts = _points_xy(snap.foot_pos_m[:, :2], snap.foot_yaw_rad, offsets)
    ref_pts = _points_xy(now.foot_pos_m[:, :2], now.foot_yaw_rad, offsets)
    rel = sim_pts - ref_pts - com_error[:2]
    stance = np.asarray(now.contact)
    e_feet = float(np.mean(np.sum(rel[stance] ** 2, axis=-1))) if stance.any() else 0.0
    e_pose = w.rotation * e_rot + w.com * e_com + w.feet * e_feet
    lin, ang = snap.lin_vel_mps - now.com_vel_mps, snap.ang_vel_radps - now.ang_vel_radps
    e_vel = w.linear_velocity * float(lin @ lin) + w.angular_velocity * float(ang @ ang)
    heading = math.exp(w.heading * (math.cos(_yaw(snap.rot) - target_heading) - 1.0))
    reward = math.exp(-w.pose_scale * e_pose) * math.exp(-w.velocity_scale * e_vel) * heading
    return {
        "reward": reward,
        "e_rot": e_rot,
        "e_com": e_com,
        "e_feet": e_feet,
        "e_pose": e_pose,
        "e_vel": e_vel,
        "heading_term": heading,
    }


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("SRBTrack-Walk-v0", {"terrain": {"kind": "heightfield", "amplitude_m": 0.1}}),
        ("SRBTrack-Run-v0", {"reference_anchor": "body", "pushes": {"interval_s": 0.3}}),
        ("SRBTrack-Jump-v0", {"terrain": {"kind": "slope", "angle_deg": 8.0}}),
        (
            "SRBTrack-Walk-v0",
            {
                "reference_anchor": "root",
                "heading_commands": {"interval_s": 0.5},
                "phase_params": {"signed_stride": True},
            },
        ),
    ],
)
def test_observation_and_reward_equal_independent_computations(env_id, kwargs):
    env = gym.make(env_id, **kwargs).unwrapped
    offsets = env.ref.contact_offsets_m
    weights = env.task_config.reward_weights
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=1)
    expected = expected_observation(env.snapshot(), env.terrain, info["target_heading_rad"])
    np.testing.assert_allclose(obs, expected, atol=2e-5)
    # Without a command the target is the reference's heading, with one the command.
    yaw_ref = _yaw(env.snapshot().reference.rot)
    if env.heading_commands is None:
        assert info["target_heading_rad"] == pytest.approx(yaw_ref)
    checked = 0
    for _ in range(120):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 10))
        snap = env.snapshot()
        target = info["target_heading_rad"]
        expected_obs = expected_observation(snap, env.terrain, target)
        for i, name in enumerate(OBS_NAMES):
            assert obs[i] == pytest.approx(expected_obs[i], abs=2e-5), name
        expected = expected_reward_terms(snap, offsets, weights, target)
        for name, value in expected.items():
            assert info["reward_terms"][name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
        assert reward == info["reward_terms"]["reward"]
        # info and the snapshot agree on the shared quantities.
        np.testing.assert_array_equal(info["contact_forces_n"], snap.contact_force_n.reshape(-1, 3))
        np.testing.assert_array_equal(info["push_force_n"], snap.push_force_n)
        np.testing.assert_array_equal(info["reference_com_pos_m"], snap.reference_com_pos_m)
        assert info["phase_rad"] == snap.phase_rad
        checked += 1
        if terminated or truncated:
            break
    assert checked > 20
    if env.heading_commands is not None:  # commands were drawn, away from the reference
        assert abs(info["target_heading_rad"] - _yaw(env.snapshot().reference.rot)) > 1e-3


def _slope_heights_match(env) -> None:
    info = env.step(np.zeros(10))[4]
    points = info["contact_points_m"][info["contact_active"]]
    assert len(points) > 0
    np.testing.assert_allclose(points[:, 2], env.terrain.height_m(points[:, :2]), atol=1e-12)
    assert np.abs(points[:, 2]).max() > 1e-3  # really on the slope, not at z = 0


def test_reset_options_change_the_terrain_everywhere_and_persist():
    env = gym.make("SRBTrack-Walk-v0").unwrapped
    slope = {"kind": "slope", "angle_deg": 10.0, "uphill_yaw_deg": 0.0}
    env.reset(seed=0, options={"terrain": slope, "kp": 200.0, "pushes": {"force_n": 5.0}})
    assert env.terrain.config()["kind"] == "slope"
    assert env.kp == 200.0
    assert env.config()["pushes"]["force_n"] == 5.0
    _slope_heights_match(env)  # the QP's contact points, not only the observation
    env.reset(seed=1)  # settings stay in force for later episodes
    assert env.terrain.config()["kind"] == "slope"
    _slope_heights_match(env)
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['terain'\]"):
        env.reset(options={"terain": "flat"})
    with pytest.raises(ValueError, match="motion"):
        env.reset(options={"motion": "run"})


def test_setting_a_configuration_attribute_says_how_instead_of_being_ignored():
    env = gym.make("SRBTrack-Walk-v0")
    for name, value in (("terrain", "slope"), ("kp", 300.0), ("pushes", None)):
        with pytest.raises(AttributeError, match=r"reset\(options="):
            setattr(env.unwrapped, name, value)


def test_curriculum_through_a_vector_env():
    vec = DummyVecEnv([lambda: gym.make("SRBTrack-Walk-v0")] * 2)
    with pytest.raises(AttributeError, match=r"reset\(options="):
        vec.set_attr("terrain", "slope")
    slope = {"kind": "slope", "angle_deg": 10.0}
    vec.set_options({"terrain": slope})
    vec.reset()
    assert [t.config()["kind"] for t in vec.get_attr("terrain")] == ["slope", "slope"]
    dones = 0
    for _ in range(400):  # past the 3 s time limit: every env auto-resets at least once
        _, _, done, infos = vec.step(np.zeros((2, 10), dtype=np.float32))
        dones += int(done.sum())
        for info in infos:
            if "contact_points_m" in info:
                points = info["contact_points_m"][info["contact_active"]]
                np.testing.assert_allclose(
                    points[:, 2], vec.get_attr("terrain")[0].height_m(points[:, :2]), atol=1e-12
                )
    assert dones >= 2
    assert [t.config()["kind"] for t in vec.get_attr("terrain")] == ["slope", "slope"]
    vec.env_method("reset", options={"terrain": "flat"})
    assert [t.config()["kind"] for t in vec.get_attr("terrain")] == ["flat", "flat"]
