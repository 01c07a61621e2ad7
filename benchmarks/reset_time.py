"""Reset time of SRBTrack with episode randomisation (``randomize``), per CPU second.

Each case resets one walk env ``--resets`` times (process CPU time, best of
``--repeats`` rounds, the cases alternating within a round so each ratio is measured
under the same load) after a warm-up that fills the height-field pool
(``srb_env.terrain.WAVE_SUM_CACHE_SIZE``). Printed in ms per reset and as a ratio to the
plain reset (no randomisation) measured in the same run:

* off: ``reset()`` without ``randomize``;
* noise only: ``randomize`` with terrain and pushes off (draws and the perturbed start);
* flat / slope / stairs / heightfield: one terrain kind drawn each reset, with pushes
  and reset noise (the default spec's other parts);
* mixed: the default spec (all four kinds, pushes, noise);
* new height field, unpooled: ``reset(options={"terrain": ...})`` with a height field of a
  new seed every reset (the grid summed from scratch: what a pool avoids).

For scale, a 3 s training episode is 180 policy steps (about 90 ms of CPU at 2000
steps/s).

Usage: PYTHONPATH=. .venv/bin/python benchmarks/reset_time.py [--resets 200] [--repeats 3]
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections.abc import Callable

from srb_env.envs import SRBTrackEnv


def _cases() -> dict[str, Callable[[], None]]:
    def randomized(spec: dict | None) -> Callable[[], None]:
        env = SRBTrackEnv(randomize=spec)
        env.reset(seed=0)
        for _ in range(300):  # warm-up: the pool of 16 seeds x 2 feature sizes is summed
            env.reset()
        return env.reset

    def unpooled() -> Callable[[], None]:
        env = SRBTrackEnv()
        env.reset(seed=0)
        seeds = itertools.count(10_000)
        return lambda: env.reset(
            options={"terrain": {"kind": "heightfield", "amplitude_m": 0.5, "seed": next(seeds)}}
        )

    cases = {
        "off": randomized(None),
        "noise only": randomized({"terrain": None, "pushes": None}),
    }
    for kind in ("flat", "slope", "stairs", "heightfield"):
        cases[kind] = randomized({"terrain": {"weights": {kind: 1.0}}})
    cases["mixed"] = randomized({})
    cases["new height field, unpooled"] = unpooled()
    return cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--resets", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cases = _cases()
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(args.repeats):
        for name, reset in cases.items():
            resets = args.resets if "unpooled" not in name else max(1, args.resets // 10)
            start = time.process_time()
            for _ in range(resets):
                reset()
            best[name] = min(best[name], (time.process_time() - start) / resets)
    base = best["off"]
    print(f"{'case':<28} {'ms/reset (CPU)':>14} {'x off':>8}")
    for name, seconds in best.items():
        print(f"{name:<28} {seconds * 1e3:>14.2f} {seconds / base:>8.1f}")


if __name__ == "__main__":
    main()
