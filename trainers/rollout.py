"""``srb-rollout``: run a policy and save the rollout file that ``mmik`` reads.

srb-rollout walk --seconds 10 -o out/walk_rollout.npz --video out/walk_srb.mp4
srb-rollout zero --env SRBTrack-Walk-v0 --env-kwargs '{"terrain": "heightfield"}' -o r.npz
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from srb_env.spatial import heading_rad
from srb_env.wrappers import RolloutRecorder
from trainers.envs import make_env
from trainers.policy import Policy
from trainers.video import FrameGrabber


def check_rollout_path(path: Path) -> None:
    """Raise ``ValueError`` unless ``path`` ends in ``.npz`` (numpy appends ``.npz`` to
    any other name, so the rollout would land in another file than the one named)."""
    if path.suffix != ".npz":
        raise ValueError(f"-o {path}: a rollout file's name must end in .npz (lower case)")


@dataclass(frozen=True)
class PlanSegment:
    """One segment of a heading plan: face ``heading_deg`` (degrees about world z,
    relative to the heading at the start) for ``duration_s`` seconds."""

    heading_deg: float
    duration_s: float


def load_plan(path: Path) -> list[PlanSegment]:
    """A heading plan from a TOML file of ``[[segment]]`` tables with ``heading_deg``
    and ``duration_s``.

    Raises:
        ValueError: unreadable TOML, no segment, an unknown or missing key, a bad value
            (the file and the segment are named).
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"--plan {path}: not a readable TOML file ({err})") from err
    unknown = sorted(set(data) - {"segment"})
    if unknown or not data.get("segment"):
        raise ValueError(f"--plan {path}: expected [[segment]] tables only, got {sorted(data)}")
    segments = []
    for i, table in enumerate(data["segment"]):
        keys = {"heading_deg", "duration_s"}
        if set(table) != keys:
            raise ValueError(f"--plan {path}: segment {i} needs exactly {sorted(keys)}")
        heading, duration = table["heading_deg"], table["duration_s"]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in (heading, duration)):
            raise ValueError(f"--plan {path}: segment {i} has a non-numeric value")
        if duration <= 0:
            raise ValueError(f"--plan {path}: segment {i} duration_s must be > 0")
        segments.append(PlanSegment(float(heading), float(duration)))
    return segments


def record_rollout(
    policy: Policy,
    env_id: str,
    env_kwargs: dict[str, Any],
    seconds: float,
    seed: int,
    video: FrameGrabber | None = None,
    plan: list[PlanSegment] | None = None,
) -> tuple[RolloutRecorder, str | None]:
    """Run one episode of up to ``seconds`` (a plan's total with ``plan``); returns the
    recorder and why it ended early.

    With ``video``, the env renders and its frames are collected there. With ``plan``,
    the heading command follows its segments (the policy must be a steered one, trained
    with ``reference_anchor="root"`` and heading commands: docs/steering.md).
    """
    if plan is not None:
        seconds = sum(segment.duration_s for segment in plan)
    kwargs = {**env_kwargs, "episode_s": seconds}
    if video is not None:
        kwargs["render_mode"] = "rgb_array"
    env = RolloutRecorder(make_env(env_id, kwargs), policy=policy.name)
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    action_dim = env.action_space.shape[0]
    steps = round(seconds * base.policy_hz)
    start_heading = heading_rad(base.snapshot().rot)
    starts = {}
    if plan is not None:
        begin = 0.0
        for segment in plan:
            starts[round(begin * base.policy_hz)] = segment.heading_deg
            begin += segment.duration_s
    for step in tqdm(range(steps), unit="step", leave=False):
        if step in starts:
            base.set_command(start_heading + math.radians(starts[step]))
        obs, _, terminated, truncated, info = env.step(policy(obs, action_dim))
        if video is not None:
            video.after_step(env, step)
        if terminated:
            return env, info.get("termination_reason")
        if truncated:
            break
    return env, None
