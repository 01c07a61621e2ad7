"""``srb-rollout``: run a policy and save the rollout file that ``mmik`` reads.

srb-rollout walk --seconds 10 -o out/walk_rollout.npz --video out/walk_srb.mp4
srb-rollout zero --env SRBTrack-Walk-v0 --env-kwargs '{"terrain": "heightfield"}' -o r.npz
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from srb_env.atomic import atomic_path
from srb_env.envs.rendering import write_video
from srb_env.wrappers import RolloutRecorder
from trainers.config import ConfigError
from trainers.envs import make_env
from trainers.policy import Policy

#: Frame rate of ``--video`` (every other step of the 60 Hz policy).
VIDEO_FPS = 30.0


def record_rollout(
    policy: Policy,
    env_id: str,
    env_kwargs: dict[str, Any],
    seconds: float,
    seed: int,
    frames: list[np.ndarray] | None = None,
) -> tuple[RolloutRecorder, str | None]:
    """Run one episode of up to ``seconds``; returns the recorder and why it ended early.

    When ``frames`` is a list, rendered RGB frames at ``VIDEO_FPS`` are appended to it.
    """
    kwargs = {**env_kwargs, "episode_s": seconds}
    if frames is not None:
        kwargs["render_mode"] = "rgb_array"
    env = RolloutRecorder(make_env(env_id, kwargs), policy=policy.name)
    obs, _ = env.reset(seed=seed)
    action_dim = env.action_space.shape[0]
    every = max(1, round(env.unwrapped.policy_hz / VIDEO_FPS))
    steps = round(seconds * env.unwrapped.policy_hz)
    for step in tqdm(range(steps), unit="step", leave=False):
        obs, _, terminated, truncated, info = env.step(policy(obs, action_dim))
        if frames is not None and step % every == 0:
            frames.append(env.render())
        if terminated:
            return env, info.get("termination_reason")
        if truncated:
            break
    return env, None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="srb-rollout", description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", help="shipped policy name, run directory, model.zip, or 'zero'")
    parser.add_argument("-o", "--out", type=Path, required=True, help="rollout file (.npz)")
    parser.add_argument("--env", default="SRBTrack-Walk-v0", help="Gymnasium id")
    parser.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON env keywords")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--video", type=Path, help="also write a video of the SRB (.mp4 or .gif)")
    args = parser.parse_args(argv)
    if args.video is not None and args.video.suffix.lower() not in (".mp4", ".gif"):
        print(f"srb-rollout: --video {args.video} must end in .mp4 or .gif", file=sys.stderr)
        return 2
    frames: list[np.ndarray] | None = [] if args.video is not None else None
    try:
        policy = Policy.load(args.policy)
        env, fell = record_rollout(
            policy, args.env, args.env_kwargs, args.seconds, args.seed, frames
        )
    except (ConfigError, FileNotFoundError, ValueError, TypeError) as err:
        print(f"srb-rollout: {err}", file=sys.stderr)
        return 2
    path = env.save(args.out)
    rollout = env.rollout()
    env.close()
    note = f" (ended early: {fell})" if fell else ""
    print(f"rollout: {path}, {rollout.num_steps} steps, {rollout.time_s[-1]:.2f} s{note}")
    if frames:
        with atomic_path(args.video) as tmp:
            write_video(frames, tmp, VIDEO_FPS)
        print(f"video: {args.video}, {len(frames)} frames at {VIDEO_FPS:.0f} fps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
