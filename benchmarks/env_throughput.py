"""Env throughput: policy steps per second of SRBTrack, on one core and over all cores.

Measured in one run, each case best of ``--repeats`` rounds (the least disturbed one):

  (a) one env on one core (``gym.make``, zero or uniform random actions, reset on
      termination or truncation), wall time and process CPU time;
  (b) vector envs over the cores: ``trainers.batched_vec_env.BatchedSubprocVecEnv``
      (16 envs / one worker per core; as training runs it, with only the info keys SB3
      reads, and with every info key) and SB3's ``SubprocVecEnv`` (16 envs, one process
      each), wall time and the CPU time of the main process plus its workers;

printed as ratios against DeepMimic's pybullet environment measured in the same run on one
core (its ``PyBulletDeepMimicEnv`` driven exactly as its gym wrapper's ``step`` drives it:
reward, action, 8 physics steps of 1/240 s, state: a 30 Hz policy) and against Gymnasium's
MuJoCo ``Humanoid-v5`` (``gym.make``, one env on one core, the same actions and resets; a
66.7 Hz policy, 5 MuJoCo steps of 3 ms), per CPU second and by wall time, with the paper's
figure of about 2000 steps/s as a reference line. Simulated seconds per wall second is steps/s
divided by the policy rate (60 Hz here, 30 Hz for DeepMimic).

Wall-clock figures depend on what else runs on the machine (other training runs share its
cores), CPU-time figures much less: both are printed. For a vector env, "per CPU s" counts
the CPU seconds of all its processes; "x cores" multiplies it by the number of cores, the
rate the cores would give if they were free.

The contact QP's solvers (``--qp-solvers``, default ``osqp,box``; the env's ``qp_solver``:
OSQP, the solver of record, or the exact compiled box solver, with which a policy step is
one compiled call) are compared on the one env and the batched vector env (training), in
rounds alternating between the solvers, so their ratio is measured under the same load;
the other cases run with the first solver.

With ``--previous REV`` (default: the revision before the batched vector env moved its
step arrays to shared memory) the one-env case and the batched vector env (training) are
also measured for that git revision, in subprocesses alternating with the current tree's,
so each speed-up is a ratio measured under the same load (both with the first of
``--qp-solvers``).

Usage: PYTHONPATH=. .venv/bin/python benchmarks/env_throughput.py
       [--env SRBTrack-Walk-v0] [--steps 6000] [--repeats 3] [--actions zero|random]
       [--qp-solvers osqp,box] [--previous REV]
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import inspect
import multiprocessing
import os
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from git_revisions import ROOT, figures_of, revision_tree

#: Kwon et al. 2023: "about 2000 steps/s" of sample collection.
PAPER_STEPS_PER_S = 2000.0
#: Envs in the vector-env cases.
N_VEC_ENVS = 16
#: The revision before BatchedSubprocVecEnv's step arrays moved to shared memory.
#: (``--previous bf25de3``: before the env step was composed into compiled kernels.)
PREVIOUS_REV = "5c45782"
#: Gymnasium's MuJoCo humanoid, the other baseline.
HUMANOID = "Humanoid-v5"


@dataclass(frozen=True)
class Rate:
    """Steps per wall second and per CPU second (CPU of every process involved)."""

    wall: float
    cpu: float


def _cpu_s(pids: list[int]) -> float:
    """CPU seconds (user + system) of this process plus the given child processes."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def best_rate(run: Callable[[], int], repeats: int, pids: list[int] | None = None) -> Rate:
    """Best wall and best CPU rate of ``run`` (returns the steps it took) over ``repeats``."""
    pids = pids or []
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), _cpu_s(pids)
        steps = run()
        w1, c1 = time.perf_counter(), _cpu_s(pids)
        walls.append(steps / (w1 - w0))
        cpus.append(steps / (c1 - c0))
    return Rate(max(walls), max(cpus))


def _actions(kind: str, rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    return np.zeros(shape) if kind == "zero" else rng.uniform(-1.0, 1.0, shape)


def single_env(
    env_id: str, steps: int, repeats: int, kind: str, env_kwargs: dict | None = None
) -> tuple[Rate, float, float]:
    """(rate, policy Hz, seconds of import + make + reset + first step) of one env."""
    start = time.perf_counter()
    import gymnasium as gym

    import srb_env  # noqa: F401  (registers the ids)

    env = gym.make(env_id, **(env_kwargs or {}))
    env.reset(seed=0)
    env.step(np.zeros(10))
    startup = time.perf_counter() - start
    rng = np.random.default_rng(0)

    def run() -> int:
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(_actions(kind, rng, (10,)))
            if terminated or truncated:
                env.reset()
        return steps

    run()  # warm-up
    return best_rate(run, repeats), env.unwrapped.policy_hz, startup


def _batched_training(fns: list) -> Any:
    """The vector env as training runs it: one block per core, SB3's info keys only, the
    first block in this process (in revisions that have ``in_process``)."""
    from trainers.batched_vec_env import SB3_INFO_KEYS, BatchedSubprocVecEnv

    workers = min(os.cpu_count() or 1, len(fns))
    kwargs = {"n_workers": workers, "info_keys": SB3_INFO_KEYS}
    if "in_process" in inspect.signature(BatchedSubprocVecEnv).parameters:
        kwargs["in_process"] = True
    return BatchedSubprocVecEnv(fns, **kwargs)


#: The cases measured for both revisions with ``--previous``.
COMPARED_CASES = ("one env", "batched vector env")


def run_case(case: str, args: argparse.Namespace) -> Rate:
    """The rate of one of :data:`COMPARED_CASES` for the source tree on ``sys.path``, with
    the first of ``--qp-solvers``."""
    kwargs = {"qp_solver": args.qp_solvers.split(",")[0]}
    if case == "one env":
        return single_env(args.env, args.steps, args.repeats, args.actions, kwargs)[0]
    return vector_env(_batched_training, args.env, args.steps, args.repeats, args.actions, kwargs)


def case_rate_of(source_dir: str, case: str, args: argparse.Namespace) -> Rate:
    """:func:`run_case` for the source tree in ``source_dir``, in a subprocess."""
    options = ["--case-only", case, "--env", args.env, "--steps", str(args.steps)]
    options += ["--repeats", "1", "--actions", args.actions, "--qp-solvers", args.qp_solvers]
    wall, cpu = figures_of(source_dir, __file__, options)
    return Rate(wall, cpu)


def previous_and_current(rev: str, args: argparse.Namespace) -> dict[str, dict[str, Rate | str]]:
    """Best rates of revision ``rev`` and of this tree per compared case (alternating
    subprocesses): ``{case: {"previous": rate, "current": rate}}``; a case the old tree
    cannot run (an API it did not have yet) holds the reason instead of a rate."""
    best: dict[str, dict[str, Rate | str]] = {
        case: {"previous": Rate(0.0, 0.0), "current": Rate(0.0, 0.0)} for case in COMPARED_CASES
    }
    with revision_tree(rev) as tmp:
        case_rate_of(tmp, "one env", args)  # the old tree's numba compile, not timed
        for _ in range(args.repeats):
            for case in COMPARED_CASES:
                for name, path in (("previous", tmp), ("current", ROOT)):
                    old = best[case][name]
                    if isinstance(old, str):
                        continue
                    try:
                        rate = case_rate_of(path, case, args)
                    except RuntimeError as err:
                        best[case][name] = str(err).splitlines()[-1]
                        continue
                    best[case][name] = Rate(max(old.wall, rate.wall), max(old.cpu, rate.cpu))
    return best


def vector_env(
    make_vec, env_id: str, steps: int, repeats: int, kind: str, env_kwargs: dict | None = None
) -> Rate:
    """Rate (total policy steps over all envs) of a vector env of N_VEC_ENVS copies."""
    from trainers.envs import make_env

    make = functools.partial(make_env, env_id, env_kwargs or {})
    vec = make_vec([make for _ in range(N_VEC_ENVS)])
    vec.seed(0)
    vec.reset()
    rng = np.random.default_rng(0)
    rounds = max(1, steps // N_VEC_ENVS)

    def run() -> int:
        for _ in range(rounds):
            vec.step(_actions(kind, rng, (N_VEC_ENVS, 10)))  # auto-resets
        return rounds * N_VEC_ENVS

    run()  # warm-up
    try:
        # Worker processes (an in-process block's CPU time is this process's).
        pids = [p.pid for p in vec.processes if isinstance(p, multiprocessing.process.BaseProcess)]
        return best_rate(run, repeats, pids)
    finally:
        vec.close()


def solver_rates(args: argparse.Namespace, solvers: list[str]) -> dict[tuple[str, str], Rate]:
    """Best rates per (case, solver) of the one env and the batched vector env (training),
    in ``args.repeats`` rounds that alternate between the solvers."""
    best = {(case, s): Rate(0.0, 0.0) for case in COMPARED_CASES for s in solvers}
    for _ in range(args.repeats):
        for solver in solvers:
            kwargs = {"qp_solver": solver}
            rates = {
                "one env": single_env(args.env, args.steps, 1, args.actions, kwargs)[0],
                "batched vector env": vector_env(
                    _batched_training, args.env, args.steps, 1, args.actions, kwargs
                ),
            }
            for case, rate in rates.items():
                old = best[case, solver]
                best[case, solver] = Rate(max(old.wall, rate.wall), max(old.cpu, rate.cpu))
    return best


def deepmimic(steps: int, repeats: int) -> Rate | str:
    """DeepMimic's pybullet env on one core, or why it cannot run here."""
    spec = importlib.util.find_spec("pybullet_envs")
    if spec is None:
        return "pybullet_envs not installed"
    # pybullet_envs/__init__.py only registers gym ids and imports the old `gym` package
    # (not installed; the project uses gymnasium). The DeepMimic env itself needs neither:
    # load the package's modules without that __init__.
    if "pybullet_envs" not in sys.modules:
        package = types.ModuleType("pybullet_envs")
        package.__path__ = list(spec.submodule_search_locations)
        sys.modules["pybullet_envs"] = package
    try:
        import pybullet_data
        from pybullet_envs.deep_mimic.env.pybullet_deep_mimic_env import (
            InitializationStrategy,
            PyBulletDeepMimicEnv,
        )
        from pybullet_utils.arg_parser import ArgParser
    except ImportError as err:
        return f"cannot import DeepMimic's env: {err}"
    args = ArgParser()
    if not args.load_file(pybullet_data.getDataPath() + "/args/run_humanoid3d_walk_args.txt"):
        return "DeepMimic's walk arguments not found in pybullet_data"
    env = PyBulletDeepMimicEnv(
        args, False, time_step=1 / 240, init_strategy=InitializationStrategy.RANDOM
    )
    env.reset()
    agent = -1
    offset, scale = env.build_action_offset(agent), env.build_action_scale(agent)
    rest = -offset  # the zero action of the wrapper's rescaling (action / scale - offset)
    n = max(1, steps // 10)  # about 10x slower than SRBTrack: fewer steps, same duration

    def run() -> int:
        for _ in range(n):  # HumanoidDeepBulletEnv.step, 30 Hz policy
            env.calc_reward(agent)
            env.set_action(agent, rest + 0.0 / scale)
            for _ in range(8):
                env.update(1 / 240)
            env.record_state(agent)
            if env.is_episode_end():
                env.reset()
        return n

    run()
    return best_rate(run, repeats)


def humanoid(steps: int, repeats: int, kind: str) -> Rate | str:
    """Gymnasium's MuJoCo ``Humanoid-v5`` on one core, or why it cannot run here."""
    import gymnasium as gym

    try:
        env = gym.make(HUMANOID)
    except (gym.error.Error, ImportError) as err:
        return f"{HUMANOID}: {err}"
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = env.action_space.shape

    def run() -> int:
        for _ in range(steps):
            action = _actions(kind, rng, shape) * env.action_space.high  # bounds +-0.4
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        return steps

    run()
    return best_rate(run, repeats)


def print_table(rows: list[tuple[str, Rate | str, float]], cores: int) -> None:
    """The rows with their ratios against the first (DeepMimic) and second
    (``Humanoid-v5``) row, per CPU second (x cores for vector envs) and by wall time."""
    bases = [r for _, r, _ in rows[:2]]
    print(f"\nratios against DeepMimic and {HUMANOID} (one env each, this run)")
    header = (
        f"{'case':62s} {'steps/s wall':>12s} {'per CPU s':>10s} {'x cores':>8s} "
        f"{'sim s/wall s':>12s} {'DM CPU':>7s} {'DM wall':>7s} {'H5 CPU':>7s} {'H5 wall':>7s} "
        f"{'paper':>6s}"
    )
    print(header)
    print(f"{'paper (Kwon et al. 2023), reference':62s} {PAPER_STEPS_PER_S:12.0f}")
    for name, rate, hz in rows:
        if isinstance(rate, str):
            print(f"{name:62s} not run: {rate}")
            continue
        cpu = rate.cpu * (cores if "VecEnv" in name else 1)
        ratios = ""
        for base in bases:
            ok = isinstance(base, Rate)
            ratios += f" {cpu / base.cpu:6.1f}x {rate.wall / base.wall:6.1f}x" if ok else " " * 16
        print(
            f"{name:62s} {rate.wall:12.0f} {rate.cpu:10.0f} {cpu:8.0f} "
            f"{rate.wall / hz:12.1f}{ratios} {cpu / PAPER_STEPS_PER_S:5.1f}x"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="SRBTrack-Walk-v0")
    parser.add_argument("--steps", type=int, default=6000, help="policy steps per round")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--actions", choices=("zero", "random"), default="zero")
    parser.add_argument(
        "--previous",
        default=PREVIOUS_REV,
        help="git revision measured alongside in the compared cases ('' to skip)",
    )
    parser.add_argument(
        "--qp-solvers",
        default="osqp,box",
        help="comma-separated qp_solver values compared (the first runs the other cases)",
    )
    parser.add_argument("--case-only", choices=COMPARED_CASES, help=argparse.SUPPRESS)
    args = parser.parse_args()
    solvers = args.qp_solvers.split(",")
    if not solvers or any(s not in ("osqp", "box") for s in solvers):
        parser.error(f"--qp-solvers {args.qp_solvers!r}: comma-separated 'osqp' and 'box'")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.case_only:  # the subprocess of previous_and_current: print wall and CPU rate
        rate = run_case(args.case_only, args)
        print(rate.wall, rate.cpu)
        return
    cores = os.cpu_count() or 1
    load = os.getloadavg()[0]
    print(
        f"{args.env}, {args.actions} actions, {args.steps} steps per round, best of "
        f"{args.repeats}; {cores} cores, load average {load:.1f} at start"
    )

    first = {"qp_solver": solvers[0]}
    single, policy_hz, startup = single_env(args.env, args.steps, args.repeats, args.actions, first)
    print(f"startup (import srb_env + gym.make + reset + first step): {startup:.2f} s")

    from stable_baselines3.common.vec_env import SubprocVecEnv

    from trainers.batched_vec_env import BatchedSubprocVecEnv

    workers = min(cores, N_VEC_ENVS)
    rows: list[tuple[str, Rate | str, float]] = [
        ("DeepMimic pybullet env, 1 core (baseline)", deepmimic(args.steps, args.repeats), 30.0),
        (
            f"Gymnasium {HUMANOID}, 1 env, 1 core",
            humanoid(args.steps, args.repeats, args.actions),
            1 / 0.015,
        ),
        (f"{args.env}, 1 env, 1 core, {solvers[0]}", single, policy_hz),
        (
            f"BatchedSubprocVecEnv, {N_VEC_ENVS} envs / {workers} workers (training), {solvers[0]}",
            vector_env(_batched_training, args.env, args.steps, args.repeats, args.actions, first),
            policy_hz,
        ),
        (
            f"BatchedSubprocVecEnv, {N_VEC_ENVS} envs / {workers} workers, all infos, {solvers[0]}",
            vector_env(
                lambda fns: BatchedSubprocVecEnv(fns, n_workers=workers),
                args.env,
                args.steps,
                args.repeats,
                args.actions,
                first,
            ),
            policy_hz,
        ),
        (
            f"SubprocVecEnv, {N_VEC_ENVS} envs / {N_VEC_ENVS} processes, {solvers[0]}",
            vector_env(SubprocVecEnv, args.env, args.steps, args.repeats, args.actions, first),
            policy_hz,
        ),
    ]
    by_solver = solver_rates(args, solvers) if len(solvers) > 1 else {}
    case_names = {
        "one env": f"{args.env}, 1 env",
        "batched vector env": "BatchedSubprocVecEnv (training)",
    }
    for (case, solver), rate in by_solver.items():
        rows.append((f"{case_names[case]}, {solver}, alternating rounds", rate, policy_hz))
    if args.previous:
        compared = previous_and_current(args.previous, args)
        for case, rates in compared.items():
            name = case_names[case]
            rows += [
                (f"{name}, previous revision {args.previous}", rates["previous"], policy_hz),
                (f"{name}, this tree (same rounds)", rates["current"], policy_hz),
            ]
    else:
        compared = {}
    print_table(rows, cores)
    for case in COMPARED_CASES:
        for solver in solvers[1:] if by_solver else ():
            new, base_rate = by_solver[case, solver], by_solver[case, solvers[0]]
            print(
                f"qp_solver={solver} / {solvers[0]}, {case}, alternating rounds: "
                f"{new.cpu / base_rate.cpu:.2f}x (CPU), {new.wall / base_rate.wall:.2f}x (wall)"
            )
    for case, rates in compared.items():
        previous, current = rates["previous"], rates["current"]
        if isinstance(previous, str) or isinstance(current, str):
            continue
        print(
            f"this tree / {args.previous}, {case}, alternating subprocesses: "
            f"{current.cpu / previous.cpu:.2f}x (CPU), {current.wall / previous.wall:.2f}x (wall)"
        )
    print(
        "\nratios use the CPU-time rate (x cores for vector envs); wall-clock rates depend on "
        f"the machine's other load (load average now {os.getloadavg()[0]:.1f})"
    )


if __name__ == "__main__":
    main()
