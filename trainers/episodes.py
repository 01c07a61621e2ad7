"""Run a policy for seeded episodes and measure how well the SRB tracks its reference."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np

from srb_env.sim.reference_clock import ReferenceClock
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
        heading_error_deg: mean |yaw - yaw_hat| over the steps, yaw_hat the target heading
            (the command, or the reference's heading without one), wrapped, degrees.
        gait_heading_error_deg: the same against the command plus the clip's own yaw
            sway at the step's reference time (``gait_sway_rad``): a character that
            turned to every command at once, with the clip's gait, would score 0 here
            and the clip's mean |sway| (the walk's 4.3 degrees) in ``heading_error_deg``.
        turns_settled: of the target's changes by more than ``SETTLED_DEG``, the fraction
            after which the heading came within ``SETTLED_DEG`` of it within
            ``SETTLE_WINDOW_S`` (changes with less than that time left are not counted);
            None when there was none.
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
    heading_error_deg: float
    gait_heading_error_deg: float
    turns_settled: float | None

    def as_row(self) -> dict:
        return asdict(self)


#: Samples per clip cycle of the yaw sway's table.
SWAY_SAMPLES = 64


def gait_sway_rad(clock: ReferenceClock) -> tuple[np.ndarray, np.ndarray]:
    """The clip's own yaw sway over one cycle: its heading less the mean heading of the
    cycle centred on each instant (a moving average over one period, so a turning
    clip's steady turn is not sway), as (SWAY_SAMPLES,) reference times in [0, T) and
    sways (rad); periodic in the reference time."""
    period = clock.period_s
    grid = np.arange(2 * SWAY_SAMPLES) * (period / SWAY_SAMPLES) - period / 2
    yaw = np.unwrap([heading_rad(clock.at(t).rot) for t in grid])
    window = np.convolve(yaw, np.ones(SWAY_SAMPLES) / SWAY_SAMPLES, mode="valid")
    centre = SWAY_SAMPLES // 2  # window j spans samples j .. j + SWAY_SAMPLES - 1
    times = grid[centre : centre + SWAY_SAMPLES]
    return times, _wrap(yaw[centre : centre + SWAY_SAMPLES] - window[:SWAY_SAMPLES])


#: A heading within this of its target counts as settled (issue 12's target, degrees).
SETTLED_DEG = 10.0
#: The time a turn gets to settle (s).
SETTLE_WINDOW_S = 2.0


def turns_settled(
    time_s: np.ndarray, heading_rad: np.ndarray, target_rad: np.ndarray
) -> float | None:
    """The fraction of target changes by more than ``SETTLED_DEG`` after which the
    heading came within ``SETTLED_DEG`` of the new target within ``SETTLE_WINDOW_S``.

    Args:
        time_s: (N,) step times; heading_rad, target_rad: (N,) heading and target.
    """
    tol = np.radians(SETTLED_DEG)
    error = np.abs(_wrap(heading_rad - target_rad))
    changes = np.flatnonzero(np.abs(_wrap(np.diff(target_rad))) > tol) + 1
    settled = []
    for start in changes:
        if time_s[-1] - time_s[start] < SETTLE_WINDOW_S:
            continue
        window = (time_s >= time_s[start]) & (time_s <= time_s[start] + SETTLE_WINDOW_S)
        settled.append(bool((error[window] < tol).any()))
    return float(np.mean(settled)) if settled else None


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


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
    times, headings, targets, gait_targets = [], [], [], []
    sway_t, sway = gait_sway_rad(base.simulation.clock)
    period = base.simulation.clock.period_s
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(policy(obs, action_dim))
        fallbacks += bool(info["qp_fallback"])
        if video is not None:
            video.after_step(env, len(rewards))
        rewards.append(reward)
        snap = base.snapshot()
        now = snap.reference
        times.append(snap.time_s)
        headings.append(heading_rad(snap.rot))
        targets.append(info["target_heading_rad"])
        commanded = base.task.heading_command_rad is not None  # else the target sways
        gait_targets.append(
            targets[-1] + commanded * np.interp(now.time_s % period, sway_t, sway, period=period)
        )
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
        heading_error_deg=float(
            np.degrees(np.mean(np.abs(_wrap(np.array(headings) - np.array(targets)))))
        ),
        gait_heading_error_deg=float(
            np.degrees(np.mean(np.abs(_wrap(np.array(headings) - np.array(gait_targets)))))
        ),
        turns_settled=turns_settled(np.array(times), np.array(headings), np.array(targets)),
    )
