"""Whole-pipeline speed: seconds of compute per 1 s of full-body motion, one core.

Stages, as in the paper's Table 1 (walk: policy 0.007 s, QP simulation 0.061 s, MMIK
0.23 s, total 0.29 s per second of motion, about 4x real time): the policy's forward
pass, the SRBTrack env step (QP simulation, feet, phase, observation, reward), and
MMIK at 30 fps output. Target (issue 5): the whole pipeline at least 10x real time.

Times are process CPU seconds (everything runs in this one process, single-threaded),
so that other jobs on the machine do not inflate them; wall time would.

The policy is the shipped walk policy if there is one, else an untrained PPO policy
of the same architecture (same compute). Episodes that end early are reset; MMIK runs
on each recorded episode. Deltas are computed once per policy (not timed, as in the
paper).

    PYTHONPATH=. .venv/bin/python benchmarks/pipeline_speed.py [--seconds 10]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, before numpy loads its BLAS

import argparse  # noqa: E402
import time  # noqa: E402

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

import srb_env  # noqa: E402, F401
from mmik.cli import stand_in_deltas  # noqa: E402
from mmik.retarget import retarget  # noqa: E402
from srb_env.wrappers import RolloutRecorder  # noqa: E402
from trainers.policy import Policy, shipped_policies  # noqa: E402

PAPER_WALK_S_PER_S = {"policy": 0.007, "simulation": 0.061, "mmik": 0.23, "total": 0.29}
MMIK_FPS = 30.0


def load_policy(env: gym.Env) -> Policy:
    if "walk" in shipped_policies():
        return Policy.load("walk")
    layers = [64, 64]
    model = PPO(
        "MlpPolicy",
        env,
        device="cpu",
        policy_kwargs={"net_arch": {"pi": layers, "vf": layers}, "activation_fn": torch.nn.Tanh},
    )
    return Policy("untrained 2x64 (no shipped walk policy)", model)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated motion")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = RolloutRecorder(gym.make("SRBTrack-Walk-v0", episode_s=args.seconds))
    policy = load_policy(env)
    motion, ref = env.unwrapped.motion, env.unwrapped.ref
    deltas = stand_in_deltas(motion, ref, 32, MMIK_FPS)
    steps = round(args.seconds * env.unwrapped.policy_hz)
    spent = {"policy": 0.0, "simulation": 0.0, "mmik": 0.0}
    episodes, obs, seed = [], env.reset(seed=0)[0], 0
    for i in range(steps):
        start = time.process_time()
        action = policy(obs, 10)
        spent["policy"] += time.process_time() - start
        start = time.process_time()
        obs, _, terminated, truncated, _ = env.step(action)
        spent["simulation"] += time.process_time() - start
        if terminated or truncated or i == steps - 1:
            episodes.append(env.rollout())
            seed += 1
            obs = env.reset(seed=seed)[0]
    for rollout in episodes:
        if rollout.num_steps >= 4:
            start = time.process_time()
            retarget(rollout, motion, ref, deltas)  # at the deltas' 30 fps
            spent["mmik"] += time.process_time() - start
    spent["total"] = sum(spent.values())
    print(f"{policy.name}; {args.seconds:g} s of walk in {len(episodes)} episode(s); one core")
    print(f"{'stage':12s} {'s per 1 s':>10s} {'paper':>8s} {'ratio':>7s}")
    for stage, seconds in spent.items():
        per_s = seconds / args.seconds
        paper = PAPER_WALK_S_PER_S[stage]
        print(f"{stage:12s} {per_s:10.4f} {paper:8.3f} {paper / per_s:6.1f}x")
    print(
        f"real-time factor: {args.seconds / spent['total']:.1f}x (paper about 3.4x; target >= 10x)"
    )


if __name__ == "__main__":
    main()
