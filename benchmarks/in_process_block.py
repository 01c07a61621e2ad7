"""The training vector env with and without its first block in the main process.

``BatchedSubprocVecEnv`` with 16 box walks in one block per core, SB3's info keys (as
``make_training_env`` builds it), stepped with zero actions in a loop of ``--rounds``
vector steps, with ``--busy-us`` of main-process work (a busy loop, as the collection's
forward pass, normaliser and buffer take) after each step or none. The two layouts
alternate over ``--repeats`` rounds; the best round counts. Prints microseconds per
vector step (the step's own time, the busy work excluded).

Usage: PYTHONPATH=. python benchmarks/in_process_block.py [--rounds 600] [--repeats 3]
       [--busy-us 600]
"""

from __future__ import annotations

import argparse
import functools
import os
import time

import numpy as np

from trainers.batched_vec_env import BatchedSubprocVecEnv
from trainers.envs import TRAINING_INFO_KEYS, make_env

N_ENVS = 16


def step_us(venv: BatchedSubprocVecEnv, rounds: int, busy_us: float) -> float:
    """Microseconds per vector step over ``rounds`` steps, ``busy_us`` of work after each."""
    actions = np.zeros((N_ENVS, 10), np.float32)
    spent = 0.0
    for _ in range(rounds):
        started = time.perf_counter()
        venv.step(actions)
        spent += time.perf_counter() - started
        until = time.perf_counter() + busy_us * 1e-6
        while time.perf_counter() < until:
            pass
    return spent / rounds * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--busy-us", type=float, default=600.0)
    args = parser.parse_args()
    make = functools.partial(make_env, "SRBTrack-Walk-v0", {"qp_solver": "box"})
    workers = min(os.cpu_count() or 1, N_ENVS)
    print(f"{N_ENVS} box walks, {workers} blocks, load average {os.getloadavg()[0]:.1f} at start")
    venvs = {
        layout: BatchedSubprocVecEnv(
            [make] * N_ENVS, n_workers=workers, info_keys=TRAINING_INFO_KEYS, in_process=local
        )
        for layout, local in (("all blocks in workers", False), ("first block in process", True))
    }
    best: dict[tuple[str, float], float] = {}
    try:
        for venv in venvs.values():
            venv.seed(0)
            venv.reset()
            step_us(venv, args.rounds, 0.0)  # warm-up
        for _ in range(args.repeats):
            for layout, venv in venvs.items():
                for busy in (0.0, args.busy_us):
                    us = step_us(venv, args.rounds, busy)
                    best[layout, busy] = min(best.get((layout, busy), np.inf), us)
    finally:
        for venv in venvs.values():
            venv.close()
    for (layout, busy), us in best.items():
        print(f"{layout:24s} main-process work {busy:5.0f} us between steps: {us:6.0f} us a step")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
