"""Compile time of srb_env's numba kernels, by kernel and by specialisation, cold.

Runs one fresh subprocess with an empty numba cache folder and no start-up warm-up
(``srb_env.kernel_warmup``'s helper switch set, so everything compiles in the one
process, where the env first needs it), makes ``--env``, resets and steps it
``--steps`` times with zero actions (``--push``: a push at the first step, as a pushed
episode does), and records numba's ``numba:compile`` events. A kernel's time is
exclusive: its own compile (typing, lowering, LLVM optimisation and code generation of
its module, which links the kernels it calls) less the compiles of the kernels it
triggered. Printed: the total, the compiles started from Python (a kernel bound or
called by the env, inclusive of the kernels compiled for it), then one row per kernel
(its specialisations and their argument layouts), longest first.

Usage: PYTHONPATH=. .venv/bin/python benchmarks/kernel_compile_times.py [--qp-solver osqp]
       [--env SRBTrack-Walk-v0] [--terrain '{"kind": "heightfield"}'] [--steps 3] [--push]
       [--top 40]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

#: Run in the child: compile events as (name, signature, inclusive s, exclusive s, depth).
CHILD = """
import json, sys, time
import numpy as np
from numba.core import event
t0 = time.process_time()
import gymnasium as gym
import srb_env
env_id, kwargs, steps = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3])
push = sys.argv[4] == "1"
rows, stack = [], []

class Timer(event.Listener):
    def on_start(self, ev):
        stack.append([time.process_time(), 0.0])
    def on_end(self, ev):
        start, children = stack.pop()
        took = time.process_time() - start
        if stack:
            stack[-1][1] += took
        d = ev.data["dispatcher"]
        rows.append((d.py_func.__module__ + "." + d.py_func.__qualname__,
                     ", ".join(str(a) for a in ev.data["args"]), took, took - children,
                     len(stack)))

with event.install_listener("numba:compile", Timer()):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape, env.action_space.dtype)
    for i in range(steps):
        if push and i == 0:
            env.unwrapped.push(np.array([300.0, 0.0, 0.0]), 0.2)
        env.step(action)
print(json.dumps({"rows": rows, "cpu": time.process_time() - t0}))
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="SRBTrack-Walk-v0")
    parser.add_argument("--qp-solver", default="osqp")
    parser.add_argument("--terrain", default='"flat"', help="the env's terrain, as JSON")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--push", action="store_true")
    parser.add_argument("--top", type=int, default=40, help="kernels listed")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as caches, tempfile.TemporaryDirectory() as workdir:
        env = dict(os.environ, NUMBA_CACHE_DIR=os.path.join(caches, "numba"))
        env["SRB_TRACK_CACHE"] = os.path.join(caches, "srb-track")
        env["SRB_TRACK_KERNEL_HELPER"] = "1"  # no warm-up: compile where first used
        env["PYTHONPATH"] = os.pathsep.join(
            os.path.abspath(p) for p in env.get("PYTHONPATH", "").split(os.pathsep) if p
        )
        kwargs = {"qp_solver": args.qp_solver, "terrain": json.loads(args.terrain)}
        cmd = [sys.executable, "-c", CHILD, args.env, json.dumps(kwargs), str(args.steps)]
        proc = subprocess.run(
            [*cmd, "1" if args.push else "0"], cwd=workdir, env=env, capture_output=True, text=True
        )
    if proc.returncode != 0:
        raise RuntimeError(f"compile-time case failed:\n{proc.stderr}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    by_kernel: dict[str, list] = {}
    for name, signature, _, exclusive_s, _ in result["rows"]:
        by_kernel.setdefault(name, []).append((exclusive_s, signature))
    total_s = sum(e for rows in by_kernel.values() for e, _ in rows)
    print(
        f"{args.env}, qp_solver={args.qp_solver}, terrain {args.terrain}, {args.steps} steps"
        f"{', a push' if args.push else ''}: "
        f"{len(result['rows'])} compiles of {len(by_kernel)} kernels, {total_s:.2f} s "
        f"compiling; process CPU from import to the last step {result['cpu']:.2f} s\n"
    )
    print("| compile started from Python | inclusive s |")
    print("| --- | --- |")
    for name, _, inclusive_s, _, depth in result["rows"]:
        if depth == 0:
            print(f"| {name} | {inclusive_s:.2f} |")
    print("\n| kernel | compiles | exclusive s | argument types of each compile |")
    print("| --- | --- | --- | --- |")
    ranked = sorted(by_kernel.items(), key=lambda kv: -sum(e for e, _ in kv[1]))
    for name, rows in ranked[: args.top]:
        sigs = "; ".join(f"({s}) {e:.2f}" for e, s in rows) if len(rows) > 1 else ""
        print(f"| {name} | {len(rows)} | {sum(e for e, _ in rows):.2f} | {sigs[:400]} |")


if __name__ == "__main__":
    main()
