"""CPU time of one vector env worker's step per env: its envs as one block against the
per-env compiled step, in process (no pipes, no other worker), with one env's own
``step`` and ``step_into`` as the baselines.

A ``BatchedSubprocVecEnv`` worker (``trainers.batched_vec_env._WorkerVecEnv``) of
``--envs`` box envs under SB3's ``Monitor``, with training's info keys, steps from and
into its shared rows: (a) as it runs, its envs one block
(:mod:`srb_env.envs.block_step`); (b) with the block switched off, each env through
``step_into`` (the per-env path before the block); (c) one env's ``step`` and
``step_into`` in a loop. Zero actions (the walk falls now and then: resets included),
process CPU time, best of ``--repeats`` rounds that alternate between the cases, so the
ratios are taken under the same load; the block's compiled call is also timed on its
own.

Usage: PYTHONPATH=. .venv/bin/python benchmarks/worker_step.py [--envs 8]
       [--steps 400] [--repeats 5]
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from collections.abc import Callable

import numpy as np
from stable_baselines3.common.monitor import Monitor

from trainers.batched_vec_env import SharedStepBuffers, _WorkerVecEnv
from trainers.envs import TRAINING_INFO_KEYS, make_env

ENV_KWARGS = {"qp_solver": "box"}


def _worker(n_envs: int, block: bool) -> tuple[_WorkerVecEnv, SharedStepBuffers]:
    make = functools.partial(make_env, "SRBTrack-Walk-v0", ENV_KWARGS)
    worker = _WorkerVecEnv([lambda: Monitor(make()) for _ in range(n_envs)], TRAINING_INFO_KEYS)
    shared = SharedStepBuffers(n_envs, worker.observation_space, worker.action_space)
    worker.attach(shared.shm.name, n_envs, slice(0, n_envs))
    if not block:
        worker.block = None  # every env through step_into, as before the block
    worker.seed(0)
    worker.reset()
    shared.arrays["actions"][:] = 0.0
    return worker, shared


def _one_env(method: str) -> Callable[[], None]:
    env = make_env("SRBTrack-Walk-v0", ENV_KWARGS)
    env.reset(seed=0)
    action, row = np.zeros(10, np.float32), np.zeros(31, np.float32)

    def step() -> None:
        if method == "step":
            _, _, terminated, truncated, _ = env.step(action)
        else:
            _, terminated, truncated, _ = env.step_into(action, row)
        if terminated or truncated:
            env.reset()

    return step


def _us_per_env_step(step: Callable[[], object], calls: int, envs_per_call: int) -> float:
    start = time.process_time()
    for _ in range(calls):
        step()
    return (time.process_time() - start) / calls / envs_per_call * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=8, help="envs in the worker")
    parser.add_argument("--steps", type=int, default=400, help="vector steps per round")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    (block, block_shared), (per_env, per_env_shared) = (
        _worker(args.envs, True),
        _worker(args.envs, False),
    )
    timed_kernel = [0.0]
    cases: dict[str, tuple[Callable[[], object], int]] = {
        "worker, block (one compiled call)": (block.step_shared, args.envs),
        "worker, per-env step_into": (per_env.step_shared, args.envs),
        "one env, step_into": (_one_env("step_into"), 1),
        "one env, step": (_one_env("step"), 1),
    }
    for step, _ in cases.values():  # warm-up (compiles, if the cache is cold)
        for _ in range(100):
            step()
    kernels = block.block._kernels

    def kernel_timed(*arguments: object) -> int:
        start = time.process_time()
        out = kernels[0](*arguments)
        timed_kernel[0] += time.process_time() - start
        return out

    best = dict.fromkeys(cases, np.inf)
    for _ in range(args.repeats):
        for name, (step, per_call) in cases.items():
            calls = args.steps if per_call > 1 else args.steps * args.envs
            best[name] = min(best[name], _us_per_env_step(step, calls, per_call))
    block.block._kernels = (kernel_timed, *kernels[1:])
    total = _us_per_env_step(block.step_shared, args.steps, args.envs)
    kernel = timed_kernel[0] / args.steps / args.envs * 1e6
    print(
        f"{args.envs} envs, {args.steps} vector steps per round, best of {args.repeats}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    base = best["worker, per-env step_into"]
    print(f"{'case':40s} {'us per env step (CPU)':>22s} {'per-env path / case':>20s}")
    for name, us in best.items():
        print(f"{name:40s} {us:22.1f} {base / us:19.2f}x")
    print(f"the block's compiled call: {kernel:.1f} of {total:.1f} us per env step (one round)")
    for worker, shared in ((block, block_shared), (per_env, per_env_shared)):
        worker.close()
        shared.close()


if __name__ == "__main__":
    main()
