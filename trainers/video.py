"""Grab rendered frames of an SRBTrack env while a policy runs, and write them as a video."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from srb_env.atomic import atomic_path
from srb_env.envs.rendering import write_video

#: Frame rate of the videos (every other step of the 60 Hz policy).
VIDEO_FPS = 30.0
VIDEO_SUFFIXES = (".mp4", ".gif")


def check_video_path(path: Path) -> None:
    """Raise ``ValueError`` unless ``path`` ends in a supported suffix."""
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"video {path} must end in one of {VIDEO_SUFFIXES}")


class FrameGrabber:
    """Collects ``env.render()`` frames at ``VIDEO_FPS`` (env made with render_mode="rgb_array")."""

    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []

    def after_step(self, env: gym.Env, step: int) -> None:
        """Call after each env step (0-based ``step``)."""
        every = max(1, round(env.unwrapped.policy_hz / VIDEO_FPS))
        if step % every == 0:
            self.frames.append(env.render())

    def save(self, path: Path) -> Path:
        """Write the frames (atomically) as MP4 or GIF."""
        check_video_path(path)
        with atomic_path(path) as tmp:
            write_video(self.frames, tmp, VIDEO_FPS)
        return path
