"""The numba kernels compiled once, up front, with a message and a progress line.

srb_env's per-step kernels are numba functions cached on disk (``cache=True``). A fresh
install (or a new numba, or edited sources) compiles them at the first reset and step,
in which nothing would be printed. :func:`ensure_compiled`, run by ``import srb_env``,
does the compile of the default path (``qp_solver="osqp"``) at once when the kernels'
stamp (the sources' sizes and times, numba's version, its cache folder and the CPU: what
numba keys its cache on) differs from the one recorded after the last compile, and then
records the stamp; later imports only compare the stamp (a few ``stat`` calls).

The compile runs in two processes at once, which both write numba's cache: this one
steps one env (compiling the simulation's per-QP-step kernels), while a helper process
compiles the task's kernels and the contact QP's; this process then loads those from the
cache. The box solver's kernels (``qp_solver="box"``) compile where that path is first
bound (:func:`srb_env.compiled.specialise`). Every compile of srb_env's kernels inside
:func:`announce_compiles` (the warm-up, every ``specialise``) says so and a tqdm bar
counts the kernels compiled (the helper's too). ``benchmarks/startup_time.py`` measures
the start-up cold and warm.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numba
import numpy as np
from numba.core import event
from numba.core.dispatcher import Dispatcher
from tqdm import tqdm

from srb_env.atomic import atomic_path
from srb_env.locations import cache_root

_PACKAGE_DIR = Path(__file__).resolve().parent
#: The env stepped (with the default QP solver) to compile the default path's kernels
#: (other envs and terrains add none).
WARMUP_ENV_ID = "SRBTrack-Walk-v0"
WARMUP_STEPS = 3
#: Modules whose kernels only the box QP path uses (not counted in the warm-up's bar).
BOX_ONLY_MODULES = (
    "srb_env.sim.box_qp",
    "srb_env.sim.box_stance_solver",
    "srb_env.sim.policy_step",
    "srb_env.envs.compiled_step",
)
#: Set in the helper process's environment (it runs no warm-up of its own).
HELPER_ENV = "SRB_TRACK_KERNEL_HELPER"
#: How long the warm-up waits for its helper before compiling the rest itself.
HELPER_TIMEOUT_S = 300.0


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
    compiled: no event, no message). :meth:`advance` also counts the helper's."""

    def __init__(self, count_total: Callable[[], int]):
        self.bar: tqdm | None = None
        self.count_total = count_total
        self.start_s = time.perf_counter()
        self._lock = threading.Lock()  # the helper's progress arrives on another thread

    def on_start(self, ev: event.Event) -> None:
        if self.bar is None and _is_ours(ev):
            self.open()

    def on_end(self, ev: event.Event) -> None:
        if self.bar is not None and _is_ours(ev):
            self.advance()

    def open(self) -> None:
        """Print the message and open the bar, once."""
        with self._lock:
            if self.bar is not None:
                return
            print(
                "srb-track: compiling the simulation kernels once (numba caches them; "
                "later starts load them in about 1 s)",
                file=sys.stderr,
            )
            self.bar = tqdm(
                total=self.count_total(), unit="kernel", file=sys.stderr, mininterval=0.5
            )

    def advance(self) -> None:
        """Count one kernel compiled (here or in the helper)."""
        self.open()
        with self._lock:
            if self.bar.n >= self.bar.total:  # an estimate passed (a second signature)
                self.bar.total = self.bar.n + 1
            self.bar.update()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.total = self.bar.n
            self.bar.close()
            elapsed_s = time.perf_counter() - self.start_s
            print(f"srb-track: kernels compiled in {elapsed_s:.1f} s", file=sys.stderr)


_announcing = False  # a _KernelBar is listening (the calls nest: one bar at a time)


@contextmanager
def announce_compiles(
    kernel: Dispatcher | None = None, skip_modules: tuple[str, ...] = ()
) -> Iterator[_KernelBar | None]:
    """Within this block, the first compile of one of srb_env's kernels prints a message
    and opens a progress bar counting the kernels compiled; nothing is printed when all
    load from the cache. The bar's total: the kernels ``kernel`` calls, if given, else
    those of srb_env's modules but ``skip_modules``, that are not compiled yet. Yields
    the bar's listener, or None in a nested block (it shares the outer bar)."""
    global _announcing
    if _announcing or numba.config.DISABLE_JIT:
        yield None
        return
    if kernel is None:
        progress = _KernelBar(lambda: _num_uncompiled(_module_kernels(skip_modules)))
    else:
        progress = _KernelBar(lambda: _num_uncompiled(_called_kernels(kernel)))
    _announcing = True
    try:
        with event.install_listener("numba:compile", progress):
            yield progress
    finally:
        _announcing = False
        progress.close()


def _is_ours(ev: event.Event) -> bool:
    return ev.data["dispatcher"].py_func.__module__.startswith("srb_env.")


def _module_kernels(skip_modules: tuple[str, ...]) -> list[Dispatcher]:
    """The numba kernels defined in srb_env's modules imported so far, but for
    ``skip_modules``."""
    kernels = {
        id(value): value
        for name, module in list(sys.modules.items())
        if name.startswith("srb_env.") and name not in skip_modules
        for value in vars(module).values()
        if isinstance(value, Dispatcher)
    }
    return list(kernels.values())


def _called_kernels(kernel: Dispatcher) -> list[Dispatcher]:
    """``kernel`` and the kernels it calls by name, recursively, but for those below a
    kernel already compiled (numba links their code from its cache)."""
    found, todo = {}, [kernel]
    while todo:
        current = todo.pop()
        if id(current) in found:
            continue
        found[id(current)] = current
        if not current.overloads:
            names = current.py_func.__globals__
            todo += [
                names[n]
                for n in current.py_func.__code__.co_names
                if isinstance(names.get(n), Dispatcher)
            ]
    return list(found.values())


def _num_uncompiled(kernels: list[Dispatcher]) -> int:
    """Of ``kernels``, those with nothing compiled yet and not inlined into their callers
    (the bar's total: about right, a kernel may compile for two signatures or not at
    all)."""
    return sum(
        1
        for kernel in kernels
        if not kernel.overloads and kernel.targetoptions.get("inline", "never") == "never"
    )


class _LinePrinter(event.Listener):
    """(In the helper) one line on stdout per srb_env kernel compiled."""

    def on_start(self, ev: event.Event) -> None:
        pass

    def on_end(self, ev: event.Event) -> None:
        if _is_ours(ev):
            print("compiled", flush=True)


def _helper_share() -> None:
    """The helper process's share of the warm-up: the task's observation and reward
    (bound at ``gym.make``, the other kernels bound there left unbound) and the contact
    QP's kernels (one OSQP solve on four stance points), for the argument types the env
    passes them. About half of the compile (the integrator, the phase rate and the
    simulation's per-QP-step kernels are the other process's)."""
    import gymnasium as gym

    from srb_env import compiled
    from srb_env.sim.reference_clock import anchored_reference, reference_at
    from srb_env.sim.rigid_body import integrate_arrays
    from srb_env.sim.substep import substep_inputs, tracking_target
    from srb_env.task.phase import phase_rate

    compiled.DEFERRED.update(
        (
            substep_inputs,
            tracking_target,
            reference_at,
            anchored_reference,
            phase_rate,
            integrate_arrays,
        )
    )
    with event.install_listener("numba:compile", _LinePrinter()):
        sim = gym.make(WARMUP_ENV_ID).unwrapped.simulation
        contacts = sim.contacts
        for i in range(len(contacts.active)):  # a rectangle of points under the body
            contacts.points_m[i] = (
                0.1 - 0.2 * (i % 2),
                0.1 - 0.2 * (2 * i // len(contacts.active)),
                0.0,
            )
            contacts.normals[i] = (0.0, 0.0, 1.0)
            contacts.active[i] = True
        sim.srb.state.position_m[2] = 0.9  # the body above them
        sim.srb.qp.solve(
            sim.srb.state, np.zeros(6), contacts.points_m, contacts.active, contacts.normals
        )


def _start_helper() -> subprocess.Popen | None:
    """The helper process (this interpreter, this srb_env), or None if it cannot start."""
    root = str(_PACKAGE_DIR.parent)
    code = (
        f"import sys; root = {root!r}; sys.path[:0] = [] if root in sys.path else [root]; "
        "from srb_env import kernel_warmup; kernel_warmup._helper_share()"
    )
    try:
        return subprocess.Popen(
            [sys.executable, "-c", code],
            env={**os.environ, HELPER_ENV: "1"},
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
    except OSError:
        return None


def _follow(helper: subprocess.Popen, progress: _KernelBar | None) -> threading.Thread:
    """A thread advancing ``progress`` with each line the helper prints."""

    def follow() -> None:
        for _ in helper.stdout:
            if progress is not None:
                progress.advance()

    thread = threading.Thread(target=follow, daemon=True)
    thread.start()
    return thread


def _step_kernels_called_from_python() -> None:
    """Compile the action's kernels, which an env step calls from Python (with the
    argument types of that call), so that the first step after the helper's share has
    only cached kernels to load."""
    from srb_env.task.action import ACTION_DIM, scale_action, velocity_offset_world

    scale_action(np.zeros(ACTION_DIM))
    velocity_offset_world(0.0, np.zeros(3), np.zeros(3))


def _step_once(progress: _KernelBar | None) -> None:
    import gymnasium as gym

    helper = _start_helper()
    try:
        follower = None if helper is None else _follow(helper, progress)
        env = gym.make(WARMUP_ENV_ID)
        env.reset(seed=0)
        _step_kernels_called_from_python()  # here, while the helper compiles its share
        if helper is not None:  # its kernels load from the cache, unless it failed
            try:
                helper.wait(HELPER_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                helper.kill()
            follower.join()
        for _ in range(WARMUP_STEPS):
            env.step(np.zeros(env.action_space.shape, env.action_space.dtype))
        env.close()
    finally:  # no helper outlives the warm-up (after an error here it is stopped)
        if helper is not None:
            helper.kill()
            helper.wait()


def ensure_compiled() -> None:
    """Compile (or load) the default path's kernels now if the stamp says they may not
    be cached.

    A compile that fails is reported on stderr and left to happen (and fail) where the
    kernel is first used; a stamp that cannot be written only means the check runs
    again next time.
    """
    if numba.config.DISABLE_JIT or os.environ.get(HELPER_ENV):
        return
    stamp, path = kernels_stamp(), stamp_path()
    try:
        if path.read_text() == stamp:
            return
    except OSError:
        pass
    try:
        with announce_compiles(skip_modules=BOX_ONLY_MODULES) as progress:
            _step_once(progress)
    except Exception as err:  # noqa: BLE001  (the real use will raise it again)
        print(f"srb-track: the kernel compile failed: {err!r}", file=sys.stderr)
        return
    try:
        with atomic_path(path) as tmp:
            tmp.write_text(stamp)
    except OSError:
        pass
