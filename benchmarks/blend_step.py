"""What a blend costs per env step: walk_steer -> run_steer blended over 1 s, box solver.

During a blend the PD gains, the steer lead and the capture gain change every step, and
the simulation's compiled policy step follows them. Measured on one episode (heading
commands off): the CPU time of each env step with the policies' forward passes, the
steps while the blend runs against the steady steps of the same episode before it (the
baseline in the same run), median over the steps, best of ``--rounds`` episodes.

    .venv/bin/python benchmarks/blend_step.py [--rounds 5] [--previous REV]

With ``--previous REV`` the same episode is also run on that revision's tree, in
subprocesses alternating with this tree's (``benchmarks/git_revisions.py``), and the
blend step's ratio of this tree to that one is printed. Prints a markdown table
(docs/steering.md).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import gymnasium as gym  # noqa: E402
from git_revisions import ROOT, figures_of, revision_tree  # noqa: E402

import srb_env  # noqa: E402, F401  (registers the envs)
from trainers.blended_policy import BlendedController, Controller  # noqa: E402

#: Steps of A alone before the blend is asked for (the first ones warm up), and after.
STEADY_STEPS, AFTER_STEPS = 120, 60


def episode_ms() -> tuple[float, float]:
    """(steady, blending) median CPU ms per env step of one episode."""
    walk, run = Controller.load("walk_steer"), Controller.load("run_steer")
    env_id, kwargs = walk.policy.env_for(None, {"heading_commands": None, "qp_solver": "box"})
    env = gym.make(env_id, **kwargs).unwrapped
    obs, _ = env.reset(seed=3)
    driver = BlendedController(env, [walk, run])
    steady, blending = [], []
    for k in range(STEADY_STEPS + 600):
        if k == STEADY_STEPS:
            driver.start(run.name, 1.0)
        start = time.process_time()
        action = driver(obs)
        obs, *_ = env.step(action)
        driver.after_step()
        spent_ms = 1e3 * (time.process_time() - start)
        if k >= STEADY_STEPS // 2 and k < STEADY_STEPS:
            steady.append(spent_ms)
        elif driver.blending:
            blending.append(spent_ms)
        elif blending and len(steady) < STEADY_STEPS // 2 + AFTER_STEPS:
            steady.append(spent_ms)
    return statistics.median(steady), statistics.median(blending)


def best_of(rounds: int) -> tuple[float, float]:
    figures = [episode_ms() for _ in range(rounds)]
    return min(f[0] for f in figures), min(f[1] for f in figures)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--previous", help="git revision to compare against")
    parser.add_argument("--case-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.case_only:  # the subprocess of --previous: the figures on the last line
        print(*best_of(args.rounds))
        return
    rows = {"this tree": best_of(args.rounds)}
    if args.previous:
        with revision_tree(args.previous) as tmp:
            runs = {"previous": [], "this tree": []}
            for _ in range(args.rounds):
                for name, tree in (("previous", tmp), ("this tree", ROOT)):
                    runs[name].append(figures_of(tree, __file__, ["--case-only", "--rounds", "1"]))
        rows = {f"{args.previous} (previous)": runs["previous"], "this tree": runs["this tree"]}
        rows = {k: (min(f[0] for f in v), min(f[1] for f in v)) for k, v in rows.items()}
    print("| tree | steady step (ms CPU) | blend step (ms CPU) | blend / steady |")
    print("| --- | --- | --- | --- |")
    for name, (steady_ms, blend_ms) in rows.items():
        print(f"| {name} | {steady_ms:.3f} | {blend_ms:.3f} | {blend_ms / steady_ms:.2f} |")
    if args.previous:
        (_, before), (_, after) = rows.values()
        print(f"\nblend step, this tree / {args.previous}: {after / before:.2f}")


if __name__ == "__main__":
    main()
