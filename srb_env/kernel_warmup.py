"""The numba kernels compiled once, up front, with a message and a progress line.

srb_env's per-step kernels are numba functions cached on disk (``cache=True``). A fresh
install (or a new numba, or edited sources) compiles them all at the first reset and
step: about 30 s of CPU time in which nothing would be printed. :func:`ensure_compiled`,
run by ``import srb_env``, does that compile at once when the kernels' stamp (the
sources' sizes and times, numba's version, its cache folder and the CPU: what numba keys
its cache on) differs from the one recorded after the last compile: it steps one env,
and if numba compiles anything it says so and a tqdm bar counts the kernels compiled;
then it records the stamp. Later imports only compare the stamp (a few ``stat`` calls).
``benchmarks/startup_time.py`` measures both.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba.core import event
from tqdm import tqdm

from srb_env.atomic import atomic_path
from srb_env.locations import cache_root

_PACKAGE_DIR = Path(__file__).resolve().parent
#: The env stepped, with each QP solver, to compile every kernel (other envs and
#: terrains add none).
WARMUP_ENV_ID = "SRBTrack-Walk-v0"
WARMUP_STEPS = 3


def stamp_path() -> Path:
    """Where the stamp of the last completed compile is kept."""
    return cache_root() / "kernels.stamp"


def kernels_stamp() -> str:
    """A hash of what numba's on-disk cache depends on, for this process."""
    import llvmlite.binding

    sources = sorted(
        (str(p.relative_to(_PACKAGE_DIR)), p.stat().st_mtime_ns, p.stat().st_size)
        for p in _PACKAGE_DIR.rglob("*.py")
    )
    key = {
        "sources": sources,
        "package": str(_PACKAGE_DIR),
        "numba": numba.__version__,
        "python": sys.version,
        "cache_dir": os.environ.get("NUMBA_CACHE_DIR", ""),
        "cpu": llvmlite.binding.get_host_cpu_name(),
    }
    return hashlib.sha256(json.dumps(key).encode()).hexdigest()


class _KernelBar(event.Listener):
    """On numba's first compile of one of srb_env's kernels, says so and opens a tqdm bar
    that then advances with each kernel compiled (kernels loaded from the cache are not
    compiled: no event, no message)."""

    def __init__(self):
        self.bar: tqdm | None = None
        self.start_s = time.perf_counter()

    def on_start(self, ev: event.Event) -> None:
        if self.bar is None and _is_ours(ev):
            print(
                "srb-track: compiling the simulation kernels once (about 30 s of CPU time; "
                "numba caches them, later starts take about 1 s)",
                file=sys.stderr,
            )
            self.bar = tqdm(total=_num_kernels(), unit="kernel", file=sys.stderr, mininterval=0.5)

    def on_end(self, ev: event.Event) -> None:
        if self.bar is not None and _is_ours(ev):
            self.bar.update()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.total = self.bar.n
            self.bar.close()
            elapsed_s = time.perf_counter() - self.start_s
            print(f"srb-track: kernels compiled in {elapsed_s:.1f} s", file=sys.stderr)


def _is_ours(ev: event.Event) -> bool:
    return ev.data["dispatcher"].py_func.__module__.startswith("srb_env.")


def _num_kernels() -> int:
    """The numba kernels defined in srb_env's modules imported so far (the bar's total:
    about right, a kernel may compile for two signatures or not at all)."""
    kernels = {
        id(value)
        for name, module in list(sys.modules.items())
        if name.startswith("srb_env.")
        for value in vars(module).values()
        if isinstance(value, numba.core.dispatcher.Dispatcher)
    }
    return len(kernels)


def _step_once() -> None:
    import gymnasium as gym

    from srb_env.sim.contact_qp import QP_SOLVERS

    for solver in QP_SOLVERS:  # each solver path has its own kernels
        env = gym.make(WARMUP_ENV_ID, qp_solver=solver)
        env.reset(seed=0)
        for _ in range(WARMUP_STEPS):
            env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
        env.close()


def ensure_compiled() -> None:
    """Compile (or load) every kernel now if the stamp says they may not be cached.

    A compile that fails is reported on stderr and left to happen (and fail) where the
    kernel is first used; a stamp that cannot be written only means the check runs
    again next time.
    """
    if numba.config.DISABLE_JIT:
        return
    stamp, path = kernels_stamp(), stamp_path()
    try:
        if path.read_text() == stamp:
            return
    except OSError:
        pass
    progress = _KernelBar()
    try:
        with event.install_listener("numba:compile", progress):
            _step_once()
    except Exception as err:  # noqa: BLE001  (the real use will raise it again)
        print(f"srb-track: the kernel compile failed: {err!r}", file=sys.stderr)
        return
    finally:
        progress.close()
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(stamp)
    except OSError:
        pass
