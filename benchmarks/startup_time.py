"""Start-up time: from a new Python process to the first ``env.step``, cold and warm.

Each case runs in a fresh subprocess started in an empty folder (so no checkout is on
its path unless ``PYTHONPATH`` puts one there) and times ``import srb_env``,
``gym.make``, ``reset`` and the first ``step``:

  cold: numba's cache folder (``NUMBA_CACHE_DIR``) and srb-track's cache
        (``SRB_TRACK_CACHE``: reference motions, the kernels' stamp) are new and empty,
        as on a fresh install: every kernel is compiled, at ``import srb_env``
        (``srb_env.kernel_warmup``, with its message and progress line);
  warm: the same folders again, as every later start finds them (best of ``--repeats``).

Printed with wall and CPU seconds (the machine is shared: CPU time is the steadier
figure; the process's own, and with the compile's helper process, which compiles half of
the kernels beside it) and the cold start as a ratio of the warm one measured in the same run. With
``--python`` the cases run under another interpreter, e.g. a fresh venv holding a
non-editable install of the wheel.

Usage: PYTHONPATH=. .venv/bin/python benchmarks/startup_time.py [--repeats 3]
       [--env SRBTrack-Walk-v0] [--python /tmp/venv/bin/python]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

#: Run in the child: phase times (wall and CPU seconds since the process started).
CHILD = """
import json, sys, time
t = [(time.perf_counter(), time.process_time())]
import gymnasium as gym, numpy as np
from numba.core import event
import srb_env
t.append((time.perf_counter(), time.process_time()))
recorder = event.install_recorder("numba:compile")  # compiles after the warm-up: none
late = recorder.__enter__()
env = gym.make(sys.argv[1])
t.append((time.perf_counter(), time.process_time()))
env.reset(seed=0)
t.append((time.perf_counter(), time.process_time()))
env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
t.append((time.perf_counter(), time.process_time()))
wall = [b[0] - a[0] for a, b in zip(t[:-1], t[1:])]
cpu = [b[1] - a[1] for a, b in zip(t[:-1], t[1:])]
recorder.__exit__(None, None, None)
late = sum(ev.is_end for _, ev in late.buffer)
print(json.dumps({"wall": wall, "cpu": cpu, "start_cpu": t[0][1], "file": srb_env.__file__,
                  "late": late}))
"""
PHASES = ("import srb_env", "gym.make", "reset", "first step")


def run_case(python: str, env_id: str, caches: str, workdir: str) -> dict:
    """One subprocess start; phase times plus the interpreter's own start-up (wall)."""
    env = dict(os.environ)
    env["NUMBA_CACHE_DIR"] = os.path.join(caches, "numba")
    env["SRB_TRACK_CACHE"] = os.path.join(caches, "srb-track")
    if env.get("PYTHONPATH"):  # relative entries would point into workdir
        env["PYTHONPATH"] = os.pathsep.join(
            os.path.abspath(p) for p in env["PYTHONPATH"].split(os.pathsep)
        )
    start = time.perf_counter()
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(
        [python, "-c", CHILD, env_id], cwd=workdir, env=env, capture_output=True, text=True
    )
    total_s = time.perf_counter() - start
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"start-up case failed:\n{proc.stderr}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    result["total_wall"] = total_s
    result["all_cpu"] = sum(  # the process and its helper (the compile's second process)
        getattr(cpu_after, f) - getattr(cpu_before, f) for f in ("ru_utime", "ru_stime")
    )
    result["compile_message"] = "compiling the simulation kernels" in proc.stderr
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--python", default=sys.executable, help="interpreter to start")
    parser.add_argument("--env", default="SRBTrack-Walk-v0")
    parser.add_argument("--repeats", type=int, default=3, help="warm starts (best taken)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as caches, tempfile.TemporaryDirectory() as workdir:
        cold = run_case(args.python, args.env, caches, workdir)
        warm = min(
            (run_case(args.python, args.env, caches, workdir) for _ in range(args.repeats)),
            key=lambda r: r["total_wall"],
        )
    print(f"interpreter {args.python}; srb_env from {cold['file']}")
    print(f"env {args.env}; seconds from process start to the first step\n")
    print("| phase | cold wall | cold CPU | warm wall | warm CPU |")
    print("| --- | --- | --- | --- | --- |")
    for i, phase in enumerate(PHASES):
        print(
            f"| {phase} | {cold['wall'][i]:.2f} | {cold['cpu'][i]:.2f} | "
            f"{warm['wall'][i]:.2f} | {warm['cpu'][i]:.2f} |"
        )
    print(
        f"| whole process to first step (incl. interpreter start) | {cold['total_wall']:.2f} | "
        f"{cold['start_cpu'] + sum(cold['cpu']):.2f} | {warm['total_wall']:.2f} | "
        f"{warm['start_cpu'] + sum(warm['cpu']):.2f} |"
    )
    print(
        f"| the same, with the compile's helper process | | {cold['all_cpu']:.2f} | | "
        f"{warm['all_cpu']:.2f} |"
    )
    print(
        f"\ncold / warm (wall): {cold['total_wall'] / warm['total_wall']:.1f}x; "
        f"compile message shown: cold {cold['compile_message']}, "
        f"warm {warm['compile_message']}; kernels compiled after `import srb_env`: "
        f"cold {cold['late']}, warm {warm['late']}"
    )


if __name__ == "__main__":
    main()
