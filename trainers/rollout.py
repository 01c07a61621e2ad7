"""``srb-rollout``: run a policy and save the rollout file that ``mmik`` reads.

srb-rollout walk --seconds 10 -o out/walk_rollout.npz --video out/walk_srb.mp4
srb-rollout zero --env SRBTrack-Walk-v0 --env-kwargs '{"terrain": "heightfield"}' -o r.npz
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from srb_env.atomic import NotWritableError, check_writable
from srb_env.rollout_file import save_rollout
from srb_env.wrappers import RolloutRecorder
from trainers.config import ConfigError, json_object
from trainers.envs import make_env
from trainers.evaluate import add_policy_arguments
from trainers.policy import Policy
from trainers.video import VIDEO_FPS, FrameGrabber, check_video_path


def check_rollout_path(path: Path) -> None:
    """Raise ``ValueError`` unless ``path`` ends in ``.npz`` (numpy appends ``.npz`` to
    any other name, so the rollout would land in another file than the one named)."""
    if path.suffix != ".npz":
        raise ValueError(f"-o {path}: a rollout file's name must end in .npz (lower case)")


def record_rollout(
    policy: Policy,
    env_id: str,
    env_kwargs: dict[str, Any],
    seconds: float,
    seed: int,
    video: FrameGrabber | None = None,
) -> tuple[RolloutRecorder, str | None]:
    """Run one episode of up to ``seconds``; returns the recorder and why it ended early.

    With ``video``, the env renders and its frames are collected there.
    """
    kwargs = {**env_kwargs, "episode_s": seconds}
    if video is not None:
        kwargs["render_mode"] = "rgb_array"
    env = RolloutRecorder(make_env(env_id, kwargs), policy=policy.name)
    obs, _ = env.reset(seed=seed)
    action_dim = env.action_space.shape[0]
    steps = round(seconds * env.unwrapped.policy_hz)
    for step in tqdm(range(steps), unit="step", leave=False):
        obs, _, terminated, truncated, info = env.step(policy(obs, action_dim))
        if video is not None:
            video.after_step(env, step)
        if terminated:
            return env, info.get("termination_reason")
        if truncated:
            break
    return env, None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="srb-rollout", description=__doc__.split("\n\n")[0])
    add_policy_arguments(parser)
    parser.add_argument("-o", "--out", type=Path, required=True, help="rollout file (.npz)")
    parser.add_argument("--env", help="Gymnasium id (default: the policy's training env)")
    parser.add_argument("--env-kwargs", type=json_object, default={}, help="JSON env keywords")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--video", type=Path, help="also write a video of the SRB (.mp4 or .gif)")
    args = parser.parse_args(argv)
    video = FrameGrabber() if args.video is not None else None
    try:
        check_rollout_path(args.out)
        check_writable(args.out.parent, "-o")
        if args.video is not None:
            check_video_path(args.video)
            check_writable(args.video.parent, "--video")
        policy = Policy.load(args.policy, args.trust_pickle)
        env_id, env_kwargs = policy.env_for(args.env, args.env_kwargs)
        env, fell = record_rollout(policy, env_id, env_kwargs, args.seconds, args.seed, video)
    except (ConfigError, FileNotFoundError, NotWritableError, ValueError, TypeError) as err:
        print(f"srb-rollout: {err}", file=sys.stderr)
        return 2
    rollout = env.rollout()
    path = save_rollout(args.out, rollout)
    env.close()
    note = f" (ended early: {fell})" if fell else ""
    print(f"rollout: {path}, {rollout.num_steps} steps, {rollout.time_s[-1]:.2f} s{note}")
    if video is not None:
        print(f"video: {video.save(args.video)}, {len(video.frames)} frames at {VIDEO_FPS:.0f} fps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
