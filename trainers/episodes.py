"""Run a policy for seeded episodes and measure how well the SRB tracks its reference."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np

from srb_env.spatial import heading_rad
from trainers.policy import Policy
from trainers.video import FrameGrabber


@dataclass(frozen=True)
class EpisodeStats:
    """One episode.

    Attributes:
        seed: the reset seed.
        survived: reached the time limit without terminating.
        duration_s: simulated time (the time to fall when it did not survive).
        com_error_cm: mean distance between the SRB's COM and the reference's (in world
            position: with ``reference_anchor="body"`` this is the drift from the path).
        velocity_error_mps: mean norm of the SRB's COM velocity minus the reference's.
        foot_error_cm: mean touch-down error of the feet relative to the COM, in the
            heading frame: |R_yaw^T (f - p) - R_hat_yaw^T (f_hat - p_hat)| horizontally,
            f the simulated foot at touch-down and f_hat the reference foot then; None
            when no foot touched down.
        mean_reward: mean per-step reward.
        termination: why it ended early, or None.
        qp_fallbacks: steps whose contact forces were a QP fallback (info ``qp_fallback``).
    """

    seed: int
    survived: bool
    duration_s: float
    com_error_cm: float
    velocity_error_mps: float
    foot_error_cm: float | None
    mean_reward: float
    termination: str | None
    qp_fallbacks: int

    def as_row(self) -> dict:
        return asdict(self)


def _heading_offset(point_xy: np.ndarray, com: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    d = point_xy - com[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def run_episode(
    env: gym.Env, policy: Policy, seed: int, video: FrameGrabber | None = None
) -> EpisodeStats:
    """One episode of ``policy`` on ``env`` (an SRBTrack env), reset with ``seed``; with
    ``video``, its frames are collected there (the env must render rgb_array)."""
    obs, info = env.reset(seed=seed)
    base = env.unwrapped
    action_dim = env.action_space.shape[0]
    stance = base.snapshot().contact
    com_errors, velocity_errors, foot_errors, rewards = [], [], [], []
    terminated = truncated = False
    fallbacks = 0
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs, action_dim))
        fallbacks += bool(info["qp_fallback"])
        if video is not None:
            video.after_step(env, len(rewards))
        rewards.append(reward)
        snap = base.snapshot()
        now = snap.reference
        com_errors.append(np.linalg.norm(snap.com_pos_m - snap.reference_com_pos_m))
        velocity_errors.append(np.linalg.norm(snap.lin_vel_mps - now.com_vel_mps))
        landed = snap.contact & ~stance
        stance = snap.contact
        if landed.any():
            yaw = heading_rad(snap.rot)
            sim = _heading_offset(snap.foot_pos_m[landed, :2], snap.com_pos_m, yaw)
            ref = _heading_offset(now.foot_pos_m[landed, :2], now.com_pos_m, now.yaw_rad)
            foot_errors.extend(np.linalg.norm(sim - ref, axis=-1))
    return EpisodeStats(
        seed=seed,
        survived=bool(truncated and not terminated),
        duration_s=snap.time_s,
        com_error_cm=100 * float(np.mean(com_errors)),
        velocity_error_mps=float(np.mean(velocity_errors)),
        foot_error_cm=100 * float(np.mean(foot_errors)) if foot_errors else None,
        mean_reward=float(np.mean(rewards)),
        termination=info.get("termination_reason"),
        qp_fallbacks=fallbacks,
    )
