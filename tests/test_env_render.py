"""SRBTrack rendering: rgb_array frames, the equivalent box, MP4/GIF writing."""

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import srb_env  # noqa: F401  (registers the ids)
from srb_env.character.shapes import box_edges_of_inertia
from srb_env.envs import SRBTrackEnv
from srb_env.envs.rendering import write_video


def test_equivalent_box_has_the_inertia():
    mass, edges = 45.0, np.array([0.3, 0.4, 1.3])
    a, b, c = edges
    inertia = mass / 12 * np.diag([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(box_edges_of_inertia(mass, inertia), edges)


@pytest.fixture(scope="module")
def frames():
    env = SRBTrackEnv(
        motion="walk", render_mode="rgb_array", pushes={"times_s": [0.05], "duration_s": 0.1}
    )
    env.reset(seed=0)
    out = [env.render()]
    for _ in range(6):
        env.step(np.zeros(10))
        out.append(env.render())
    env.close()
    return out


def test_rgb_array_frames(frames):
    assert all(f.shape == (480, 640, 3) and f.dtype == np.uint8 for f in frames)
    assert frames[0].std() > 10  # not a blank image
    assert not np.array_equal(frames[0], frames[-1])  # the body moved


@pytest.mark.filterwarnings("ignore:.*Box observation space (minimum|maximum) value")
def test_gymnasium_checker_with_rendering():
    env = gym.make("SRBTrack-Walk-v0", render_mode="rgb_array").unwrapped
    gym_check_env(env)
    assert env.metadata["render_fps"] == env.policy_hz


def test_render_without_mode_warns_and_returns_none(recwarn):
    env = SRBTrackEnv(motion="walk")
    env.reset(seed=0)
    assert env.render() is None
    assert any("render_mode" in str(w.message) for w in recwarn)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_write_video(frames, tmp_path, suffix):
    path = write_video(frames, tmp_path / f"walk{suffix}", fps=60)
    back = imageio.mimread(path)
    assert len(back) == len(frames)
    assert back[0].shape[:2] == (480, 640)


def test_write_video_errors(frames, tmp_path):
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        write_video(frames, tmp_path / "walk.avi", fps=60)
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "walk.gif", fps=60)
