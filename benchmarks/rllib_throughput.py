"""Training throughput of ``srb-train --backend rllib`` (samples/s of whole PPO iterations:
sampling on the env runners plus the update) for 1, 2 and 4 env runners, as ratios
against 1 env runner and against srb-train's SB3 backend measured in the same run, on a
local Ray (loopback).

Each case: srb-train's defaults (16 envs shared out among the runners, 16 x 1024
samples per update, 10 epochs of minibatches of 256) with the env's ``qp_solver``
(``--qp-solver``), one warm-up iteration, then ``--iterations`` timed ones. The SB3
case is ``benchmarks/train_throughput.py``'s (BatchedSubprocVecEnv, 16 envs / one worker
per core), measured first and last so that a change of load shows.

Usage: PYTHONPATH=. python benchmarks/rllib_throughput.py [--runners 1 2 4]
       [--iterations 2] [--qp-solver osqp]
"""

from __future__ import annotations

import argparse
import os
import time

import ray
from ray.tune.registry import register_env
from train_throughput import srb_train_rate, walk_config

from trainers.rllib_backend import RAY_ENV_NAME, algorithm_config, ray_env, start_ray


def measure(runners: int, iterations: int, qp_solver: str) -> float:
    """Samples per second over ``iterations`` PPO iterations after a warm-up one."""
    config = walk_config(qp_solver, backend="rllib", env_runners=runners)
    start_ray(config)
    try:
        register_env(RAY_ENV_NAME, ray_env)
        algo = algorithm_config(config).build_algo()
        algo.train()
        started, samples = time.perf_counter(), 0
        for _ in range(iterations):  # each iteration's own count: the lifetime one
            # once stood still over two iterations of 1 runner (cause not found)
            samples += int(algo.train()["env_runners"]["num_env_steps_sampled"])
        rate = samples / (time.perf_counter() - started)
        algo.stop()
    finally:
        ray.shutdown()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runners", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--qp-solver", default="osqp", choices=("osqp", "box"))
    args = parser.parse_args()
    print(
        f"SRBTrack-Walk-v0, qp_solver {args.qp_solver}, {os.cpu_count()} cores, "
        f"{args.iterations} x 16384 samples per case, load average {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    sb3 = [srb_train_rate(walk_config(args.qp_solver), args.iterations)]
    print(f"srb-train (SB3 backend):   {sb3[0]:8.0f} samples/s", flush=True)
    rates = {}
    for runners in args.runners:
        rates[runners] = measure(runners, args.iterations, args.qp_solver)
        print(f"{runners} env runner(s): {rates[runners]:8.0f} samples/s", flush=True)
    sb3.append(srb_train_rate(walk_config(args.qp_solver), args.iterations))
    print(f"srb-train (SB3 backend), again: {sb3[1]:8.0f} samples/s")
    base, sb3_mean = rates[args.runners[0]], sum(sb3) / 2
    print(f"\n| env runners | samples/s | vs {args.runners[0]} runner(s) | vs SB3 backend |")
    print("| --- | --- | --- | --- |")
    for runners, rate in rates.items():
        print(f"| {runners} | {rate:.0f} | {rate / base:.2f} | {rate / sb3_mean:.2f} |")
    print(f"| SB3 backend (mean of both) | {sb3_mean:.0f} | | 1.00 |")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
