"""``srb-eval``: a policy on any SRBTrack env and keywords for K seeded episodes.

Prints a summary table and writes per-episode CSV and a markdown report::

    srb-eval walk --episodes 20 --episode-s 10
    srb-eval runs/walk --env-kwargs '{"terrain": {"kind": "slope", "angle_deg": 5}}'
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from srb_env.atomic import atomic_path
from trainers.envs import make_env
from trainers.episodes import EpisodeStats, run_episode
from trainers.policy import Policy
from trainers.video import FrameGrabber


@dataclass(frozen=True)
class EvalSummary:
    """Aggregate over episodes (means over the episodes that have the quantity)."""

    episodes: int
    survival: float
    time_to_fall_s: float | None
    com_error_cm: float
    velocity_error_mps: float
    foot_error_cm: float | None
    mean_reward: float
    qp_fallbacks: int
    heading_error_deg: float
    gait_heading_error_deg: float
    turns_settled: float | None

    @classmethod
    def of(cls, stats: list[EpisodeStats]) -> EvalSummary:
        """The summary of one or more episodes (ValueError for none)."""
        if not stats:
            raise ValueError("no episodes to summarise")
        falls = [s.duration_s for s in stats if not s.survived]
        feet = [s.foot_error_cm for s in stats if s.foot_error_cm is not None]
        turns = [s.turns_settled for s in stats if s.turns_settled is not None]
        return cls(
            episodes=len(stats),
            survival=float(np.mean([s.survived for s in stats])),
            time_to_fall_s=float(np.mean(falls)) if falls else None,
            com_error_cm=float(np.mean([s.com_error_cm for s in stats])),
            velocity_error_mps=float(np.mean([s.velocity_error_mps for s in stats])),
            foot_error_cm=float(np.mean(feet)) if feet else None,
            mean_reward=float(np.mean([s.mean_reward for s in stats])),
            qp_fallbacks=sum(s.qp_fallbacks for s in stats),
            heading_error_deg=float(np.mean([s.heading_error_deg for s in stats])),
            gait_heading_error_deg=float(np.mean([s.gait_heading_error_deg for s in stats])),
            turns_settled=float(np.mean(turns)) if turns else None,
        )


def evaluate(
    policy: Policy,
    env_id: str,
    env_kwargs: dict[str, Any],
    episodes: int,
    seed: int,
    video: FrameGrabber | None = None,
) -> list[EpisodeStats]:
    """Run ``episodes`` episodes seeded ``seed, seed + 1, ...``; with ``video``, the first
    episode's frames are collected there.

    Raises:
        ValueError: ``episodes`` < 1.
    """
    if episodes < 1:
        raise ValueError(f"episodes = {episodes} must be >= 1")
    if video is not None:
        env_kwargs = {**env_kwargs, "render_mode": "rgb_array"}
    env = make_env(env_id, env_kwargs)
    try:
        return [
            run_episode(env, policy, seed + i, video if i == 0 else None)
            for i in tqdm(range(episodes), unit="episode", leave=False)
        ]
    finally:
        env.close()


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """A GitHub markdown table of dict rows (same keys)."""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
    lines += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def write_reports(
    out_dir: Path, title: str, stats: list[EpisodeStats], summary: EvalSummary
) -> None:
    """``episodes.csv`` and ``report.md`` in ``out_dir`` (atomically)."""
    with atomic_path(out_dir / "episodes.csv") as tmp, tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[fl.name for fl in fields(EpisodeStats)])
        writer.writeheader()
        writer.writerows(s.as_row() for s in stats)
    text = f"# {title}\n\n{markdown_table([summary.__dict__])}\n\n## Episodes\n\n"
    text += markdown_table([s.as_row() for s in stats]) + "\n"
    with atomic_path(out_dir / "report.md") as tmp:
        tmp.write_text(text)
