"""Training throughput (samples/s through SB3 PPO's collect + update loop) per vector env.

Compares, on the same env and PPO settings, in the same run:
  - SubprocVecEnv with one process per env (the SB3 default for parallel envs),
  - DummyVecEnv (all envs in the main process),
  - BatchedSubprocVecEnv (n_envs in one block per core, the first in the main process,
    SB3's info keys only, as srb-train runs it), once per contact-QP solver of
    ``--qp-solvers`` (the env's ``qp_solver``; the other cases run with the first).

Usage: python benchmarks/vec_env_throughput.py [--env SRBTrack-Walk-v0] [--samples 32768]
       [--qp-solvers osqp,box]
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor, VecNormalize

from trainers.batched_vec_env import SB3_INFO_KEYS, BatchedSubprocVecEnv
from trainers.envs import make_env


def measure(make_vec, n_envs: int, env_id: str, samples: int, env_kwargs: dict) -> float:
    """Samples per second of PPO.learn (after one warm-up update)."""
    fns = [functools.partial(make_env, env_id, env_kwargs) for _ in range(n_envs)]
    env = VecNormalize(VecMonitor(make_vec(fns)), norm_reward=False)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=max(1024 // n_envs, 64),
        batch_size=256,
        device="cpu",
        policy_kwargs={
            "net_arch": {"pi": [64, 64], "vf": [64, 64]},
            "activation_fn": torch.nn.Tanh,
        },
    )
    model.learn(1024)
    start = time.perf_counter()
    model.learn(samples, reset_num_timesteps=False)
    rate = samples / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="SRBTrack-Walk-v0")
    parser.add_argument("--samples", type=int, default=32768)
    parser.add_argument("--qp-solvers", default="osqp", help="comma-separated qp_solver values")
    args = parser.parse_args()
    solvers = args.qp_solvers.split(",")
    torch.set_num_threads(1)
    cores = os.cpu_count() or 1

    def batched(fns):
        return BatchedSubprocVecEnv(
            fns, n_workers=min(cores, len(fns)), info_keys=SB3_INFO_KEYS, in_process=True
        )

    first = solvers[0]
    cases = {
        f"SubprocVecEnv, 2 envs (baseline), {first}": (SubprocVecEnv, 2, first),
        f"DummyVecEnv, 1 env, {first}": (DummyVecEnv, 1, first),
        f"DummyVecEnv, 16 envs, {first}": (DummyVecEnv, 16, first),
        f"SubprocVecEnv, 16 envs, {first}": (SubprocVecEnv, 16, first),
    }
    for solver in solvers:
        cases[f"BatchedSubprocVecEnv, 16 envs / {cores} workers, {solver}"] = (batched, 16, solver)
    print(f"env {args.env}, {args.samples} samples per case, {cores} cores")
    baseline = None
    for name, (make_vec, n, solver) in cases.items():
        rate = measure(make_vec, n, args.env, args.samples, {"qp_solver": solver})
        baseline = baseline or rate
        print(f"{name:45s} {rate:8.0f} samples/s  x{rate / baseline:.2f}")


if __name__ == "__main__":
    main()
