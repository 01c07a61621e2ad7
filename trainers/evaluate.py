"""``srb-eval``: a policy on any SRBTrack env and keywords for K seeded episodes.

Prints a summary table and writes per-episode CSV and a markdown report::

    srb-eval walk --episodes 20 --episode-s 10
    srb-eval runs/walk --env-kwargs '{"terrain": {"kind": "slope", "angle_deg": 5}}'
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from srb_env.atomic import NotWritableError, atomic_path, check_writable
from trainers.config import ConfigError, json_object
from trainers.envs import make_env
from trainers.episodes import EpisodeStats, run_episode
from trainers.policy import Policy
from trainers.video import FrameGrabber, check_video_path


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

    @classmethod
    def of(cls, stats: list[EpisodeStats]) -> EvalSummary:
        """The summary of one or more episodes (ValueError for none)."""
        if not stats:
            raise ValueError("no episodes to summarise")
        falls = [s.duration_s for s in stats if not s.survived]
        feet = [s.foot_error_cm for s in stats if s.foot_error_cm is not None]
        return cls(
            episodes=len(stats),
            survival=float(np.mean([s.survived for s in stats])),
            time_to_fall_s=float(np.mean(falls)) if falls else None,
            com_error_cm=float(np.mean([s.com_error_cm for s in stats])),
            velocity_error_mps=float(np.mean([s.velocity_error_mps for s in stats])),
            foot_error_cm=float(np.mean(feet)) if feet else None,
            mean_reward=float(np.mean([s.mean_reward for s in stats])),
            qp_fallbacks=sum(s.qp_fallbacks for s in stats),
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


def add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    """The policy argument and ``--trust-pickle``, as every command that runs one takes them."""
    parser.add_argument(
        "policy",
        help="shipped policy name, run directory, policy.json, model.zip (with its policy "
        "file), or 'zero'",
    )
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also read an SB3 model.zip that has no policy file (unpickling it runs any "
        "code it carries: only for files you trust)",
    )


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srb-eval", description=__doc__.split("\n\n")[0])
    add_policy_arguments(parser)
    parser.add_argument("--env", help="Gymnasium id (default: the policy's training env)")
    parser.add_argument(
        "--env-kwargs", type=json_object, default={}, help="JSON object of env keywords"
    )
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--episode-s", type=float, default=10.0, help="episode length (s)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/eval"), help="report directory")
    parser.add_argument("--video", type=Path, help="video of the first episode (.mp4 or .gif)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.episodes < 1:
        print(f"srb-eval: --episodes {args.episodes} must be >= 1", file=sys.stderr)
        return 2
    video = FrameGrabber() if args.video is not None else None
    try:
        check_writable(args.out, "--out")
        if args.video is not None:
            check_video_path(args.video)
            check_writable(args.video.parent, "--video")
        policy = Policy.load(args.policy, args.trust_pickle)
        env_id, env_kwargs = policy.env_for(
            args.env, {"episode_s": args.episode_s, **args.env_kwargs}
        )
        stats = evaluate(policy, env_id, env_kwargs, args.episodes, args.seed, video)
    except (ConfigError, FileNotFoundError, NotWritableError, ValueError, TypeError) as err:
        print(f"srb-eval: {err}", file=sys.stderr)
        return 2
    summary = EvalSummary.of(stats)
    title = f"{args.policy} on {env_id} {json.dumps(env_kwargs)}"
    write_reports(args.out, title, stats, summary)
    print(title)
    print(markdown_table([summary.__dict__]))
    print(f"reports: {args.out / 'report.md'}, {args.out / 'episodes.csv'}")
    if video is not None:
        print(f"video: {video.save(args.video)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
