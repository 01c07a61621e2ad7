"""Soak: many random-action steps over every SRBTrack env, terrain, friction and push.

Blocks of ``--block-steps`` steps, each on a new env whose configuration is drawn from a
seeded generator: the env id (every registered ``SRBTrack-*`` id; ``SRBTrack-v0`` with
the walk, run or jump clip), the terrain (flat; height field of amplitude 0-0.3 m and a
random seed; slope of -15 to 15 degrees; stairs of 5-20 cm rises), the friction
coefficient (0.2-1.5) and pushes (0-``--max-push-n`` N for 0.1-0.3 s every 0.5-2 s).
Actions are uniform over the action space; an episode that ends is reset (a new seed).

Counted: exceptions (make, reset or step; the first few are printed with their
traceback, the soak goes on with the next block), steps whose observation, reward or any
numeric info value is not finite, steps whose contact QP fell back (info
``qp_fallback``), and the resident memory (RSS) after the first block and at the end.
Printed as a markdown table (docs/reliability.md).

Usage: PYTHONPATH=. .venv/bin/python benchmarks/soak.py [--steps 300000]
       [--block-steps 3000] [--seed 0] [--max-push-n 2000]
"""

from __future__ import annotations

import argparse
import collections
import os
import time
import traceback
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import srb_env  # noqa: F401  (registers the ids)

#: Clips given to ``SRBTrack-v0`` (the id without a default motion).
ANY_MOTION_CLIPS = ("walk", "run", "jump")
#: Tracebacks printed in full; later exceptions are only counted.
MAX_TRACEBACKS = 3


def rss_mib() -> float:
    """Resident memory of this process (MiB), from /proc (Linux)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def draw_case(rng: np.random.Generator, env_ids: list[str], max_push_n: float) -> dict:
    """One block's env id and keywords."""
    env_id = env_ids[rng.integers(len(env_ids))]
    kwargs: dict[str, Any] = {}
    if env_id == "SRBTrack-v0":
        kwargs["motion"] = ANY_MOTION_CLIPS[rng.integers(len(ANY_MOTION_CLIPS))]
    kind = ("flat", "heightfield", "slope", "stairs")[rng.integers(4)]
    if kind == "heightfield":
        terrain = {"amplitude_m": rng.uniform(0.0, 0.3), "seed": int(rng.integers(1000))}
    elif kind == "slope":
        terrain = {"angle_deg": rng.uniform(-15.0, 15.0)}
    elif kind == "stairs":
        terrain = {"rise_m": rng.uniform(0.05, 0.2)}
    else:
        terrain = {}
    kwargs["terrain"] = {"kind": kind, **terrain}
    kwargs["friction_mu"] = rng.uniform(0.2, 1.5)
    kwargs["pushes"] = {
        "force_n": rng.uniform(0.0, max_push_n),
        "duration_s": rng.uniform(0.1, 0.3),
        "interval_s": rng.uniform(0.5, 2.0),
    }
    return {"env_id": env_id, "kwargs": kwargs}


def all_finite(obs: np.ndarray, reward: float, info: dict) -> bool:
    """Whether the observation, the reward and every numeric info value are finite."""
    if not (np.isfinite(obs).all() and np.isfinite(reward)):
        return False
    for value in info.values():
        if isinstance(value, dict):
            value = list(value.values())
        arr = np.asarray(value) if not isinstance(value, str | type(None)) else None
        if arr is not None and arr.dtype.kind in "fc" and not np.isfinite(arr).all():
            return False
    return True


def run_block(case: dict, steps: int, seed: int, counts: collections.Counter, bar: tqdm) -> None:
    """``steps`` random-action steps on one env; counts go to ``counts``."""
    env = gym.make(case["env_id"], **case["kwargs"])
    try:
        env.action_space.seed(seed)
        env.reset(seed=seed)
        counts["episodes"] += 1
        for i in range(steps):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            counts["steps"] += 1
            counts["non_finite"] += not all_finite(obs, reward, info)
            counts["qp_fallbacks"] += bool(info.get("qp_fallback", False))
            if terminated or truncated:
                counts["falls"] += terminated
                env.reset(seed=seed + 1 + i)
                counts["episodes"] += 1
            bar.update()
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--block-steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-push-n", type=float, default=2000.0)
    args = parser.parse_args()
    env_ids = sorted(i for i in gym.registry if i.startswith("SRBTrack-"))
    rng = np.random.default_rng(args.seed)
    counts: collections.Counter = collections.Counter()
    by_kind: collections.Counter = collections.Counter()
    errors: collections.Counter = collections.Counter()
    rss_start_mib = None
    start_s = time.perf_counter()
    with tqdm(total=args.steps, unit="step", mininterval=1.0) as bar:
        block = 0
        while counts["steps"] < args.steps:
            case = draw_case(rng, env_ids, args.max_push_n)
            steps = min(args.block_steps, args.steps - counts["steps"])
            before = counts["steps"]
            try:
                run_block(case, steps, args.seed * 1_000_003 + block, counts, bar)
            except Exception as err:  # noqa: BLE001  (counted and reported: the soak's point)
                key = f"{type(err).__name__}: {err}"[:200]
                if sum(errors.values()) < MAX_TRACEBACKS:
                    tqdm.write(f"exception in block {block}, case {case}:")
                    tqdm.write(traceback.format_exc())
                errors[key] += 1  # the block's remaining steps are drawn in later blocks
            by_kind[case["kwargs"]["terrain"]["kind"]] += counts["steps"] - before
            block += 1
            if rss_start_mib is None:
                rss_start_mib = rss_mib()
    wall_s = time.perf_counter() - start_s
    rss_end_mib = rss_mib()
    print(f"\n{counts['steps']} steps in {block} blocks, {wall_s:.0f} s; env ids {env_ids}")
    print("| what | count |")
    print("| --- | --- |")
    print(f"| steps | {counts['steps']} |")
    print(f"| episodes (falls) | {counts['episodes']} ({counts['falls']}) |")
    print(f"| steps per terrain | {dict(sorted(by_kind.items()))} |")
    print(f"| exceptions | {sum(errors.values())} |")
    print(f"| steps with a non-finite value | {counts['non_finite']} |")
    print(f"| QP fallbacks | {counts['qp_fallbacks']} |")
    print(
        f"| RSS after the first block, at the end (MiB) | {rss_start_mib:.0f}, {rss_end_mib:.0f} |"
    )
    for key, n in errors.items():
        print(f"exception x{n}: {key}")


if __name__ == "__main__":
    main()
