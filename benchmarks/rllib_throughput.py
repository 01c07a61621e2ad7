"""Training throughput of ``srb-train --backend rllib`` (samples/s of whole PPO iterations:
sampling on the env runners plus the update) for 1, 2 and 4 env runners, as ratios
against 1 env runner measured in the same run, on a local Ray (loopback).

Each case: srb-train's defaults (16 envs shared out among the runners, 16 x 1024
samples per update, 10 epochs of minibatches of 256), one warm-up iteration, then
``--iterations`` timed ones.

Usage: python benchmarks/rllib_throughput.py [--runners 1 2 4] [--iterations 2]
"""

from __future__ import annotations

import argparse
import os
import time

import ray
from ray.tune.registry import register_env

from trainers.config import TrainConfig
from trainers.rllib_backend import RAY_ENV_NAME, algorithm_config, ray_env, start_ray


def measure(runners: int, iterations: int) -> float:
    """Samples per second over ``iterations`` PPO iterations after a warm-up one."""
    config = TrainConfig(backend="rllib", env_runners=runners)
    start_ray(config)
    try:
        register_env(RAY_ENV_NAME, ray_env)
        algo = algorithm_config(config).build_algo()
        before = int(algo.train()["num_env_steps_sampled_lifetime"])
        started = time.perf_counter()
        for _ in range(iterations):
            after = int(algo.train()["num_env_steps_sampled_lifetime"])
        rate = (after - before) / (time.perf_counter() - started)
        algo.stop()
    finally:
        ray.shutdown()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runners", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--iterations", type=int, default=2)
    args = parser.parse_args()
    print(f"SRBTrack-Walk-v0, {os.cpu_count()} cores, {args.iterations} x 16384 samples per case")
    baseline = None
    for runners in args.runners:
        rate = measure(runners, args.iterations)
        baseline = baseline or rate
        print(f"{runners} env runner(s): {rate:8.0f} samples/s  x{rate / baseline:.2f}", flush=True)


if __name__ == "__main__":
    main()
