"""``srb-rollout``: run a policy and save the rollout file that ``mmik`` reads.

srb-rollout walk --seconds 10 -o out/walk_rollout.npz --video out/walk_srb.mp4
srb-rollout zero --env SRBTrack-Walk-v0 --env-kwargs '{"terrain": "heightfield"}' -o r.npz
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tqdm import tqdm

from srb_env.wrappers import RolloutRecorder
from trainers.envs import make_env
from trainers.policy import Policy
from trainers.video import FrameGrabber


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
