"""Time the contact-QP simulation step and justify the OSQP settings by measurement.

Records the QP problems met by a closed-loop SRB run (swaying over alternating double and
single stance on a slope, 120 Hz, reset when it drifts off), replays them through
ContactQp for several settings, through the previous revision's ContactQp (loaded from
git, ``--previous``) and through a naive baseline (the textbook qdd + lambda formulation,
rebuilt with scipy.sparse and set up in OSQP every step), and prints per-step time, mean
OSQP iterations, fallbacks, and the total-wrench and point-force errors against a BVLS
reference. Last, the closed loop itself is timed for this and the previous revision.

    PYTHONPATH=. .venv/bin/python benchmarks/qp_step.py [--steps 600] [--repeats 5] [--previous REV]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp

from srb_env.sim.contact_qp import ContactQp, ContactQpSettings
from srb_env.sim.friction_geometry import friction_pyramid
from srb_env.sim.rigid_body import (
    STANDARD_GRAVITY,
    RigidBodyParams,
    RigidBodyState,
    bias_wrench,
    mass_matrix,
)
from srb_env.sim.srb_sim import SrbSimulator, desired_acceleration
from srb_env.spatial import so3_exp
from srb_env.terrain import SlopeTerrain
from tests.qp_oracles import bvls_reference, contact_wrench_map

DT = 1 / 120
START = np.array([0.0, 0.0, 0.9])
BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
#: The revision before the polished QP: its implementation is timed alongside by default.
PREVIOUS_REV = "04f00f7"
#: The row of ContactQpSettings() in the table.
DEFAULT_NAME = "default: eps 1e-2 + polish, refine 1e-3 + polish, retry at 1e-6"
FOOT = np.array([[0.12, 0.1], [-0.12, 0.1], [0.12, -0.1], [-0.12, -0.1]])


def sway_reference(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stance mask, reference COM and orientation at QP step k of the swaying gait.

    A 1.2 s cycle of double, left, double, right stance; the reference COM sways 0.1 m
    towards the stance foot, bobs 2 cm and yaws/pitches slightly, like a slow walk on
    the spot.
    """
    t = k * DT
    phase = (t % 1.2) / 1.2
    left, right = np.array([True, True, False, False]), np.array([False, False, True, True])
    active = [np.ones(4, bool), left, np.ones(4, bool), right][int(phase * 4)]
    ref = START + np.array(
        [
            0.03 * np.sin(2 * np.pi * phase),
            0.1 * np.sin(2 * np.pi * (phase - 0.125)),
            0.02 * np.sin(4 * np.pi * phase),
        ]
    )
    return active, ref, so3_exp(np.array([0.0, 0.05 * np.sin(3 * t), 0.2 * np.sin(t)]))


def run_closed_loop(sim, n_steps: int, pd_law, record: list | None = None) -> int:
    """Sway on the slope for n_steps QP steps; returns the number of resets.

    The COM lags the reference, and a line contact (one foot) cannot stop a sideways
    fall, so the body is reset to the start when it drifts 0.2 m away (as the env's
    episodes end), keeping every problem a plausible one (cold starts included).
    """
    terrain = SlopeTerrain(angle_deg=8.0, uphill_yaw_deg=20.0)
    points = np.column_stack([FOOT, terrain.height_m(FOOT)])
    normals = terrain.normal(FOOT)
    resets = 0
    for k in range(n_steps):
        active, ref, ref_rot = sway_reference(k)
        qdd = pd_law(sim.state, ref, ref_rot, np.zeros(6))
        if record is not None:
            record.append((sim.state.copy(), qdd, points, active, normals))
        sim.step(qdd, points, active, normals, DT)
        if np.abs(sim.state.position_m - START).max() > 0.2:
            sim.reset(RigidBodyState(position_m=START.copy()))
            resets += 1
    return resets


def record_problems(n_steps: int) -> list[tuple]:
    """(state, qdd_des, points, active, normals) met by the closed loop, solved tightly."""
    tight = ContactQpSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=4000, retry_eps=None)
    sim = SrbSimulator(BODY, RigidBodyState(position_m=START.copy()), tight)
    problems: list[tuple] = []
    run_closed_loop(sim, n_steps, desired_acceleration, problems)
    return problems


def reference_forces(problem) -> np.ndarray:
    """Forces of the same QP solved by scipy's bounded least squares (BVLS) to 1e-12."""
    state, qdd, points, active, normals = problem
    return bvls_reference(BODY, state, qdd, points, active, normals)[0]


def naive_solve(problem, mu: float, w_acc: float, w_lambda: float) -> np.ndarray:
    """The textbook formulation, rebuilt and set up every step: variables (qdd, lambda)."""
    state, qdd, points, active, normals = problem
    edges = friction_pyramid(normals, mu)
    gen = contact_wrench_map(state.position_m, points, edges)
    n = gen.shape[1]
    p = sp.diags(np.concatenate([np.full(6, 2 * w_acc), np.full(n, 2 * w_lambda)]), format="csc")
    q = np.concatenate([-2 * w_acc * qdd, np.zeros(n)])
    eq = sp.hstack([sp.csc_matrix(mass_matrix(BODY, state.rotation)), sp.csc_matrix(-gen)])
    bounds = sp.hstack([sp.csc_matrix((n, 6)), sp.identity(n)])
    rhs = -bias_wrench(BODY, state)
    upper = np.where(np.repeat(active, 4), np.inf, 0.0)
    solver = osqp.OSQP()
    solver.setup(
        P=p,
        q=q,
        A=sp.vstack([eq, bounds], format="csc"),
        l=np.concatenate([rhs, np.zeros(n)]),
        u=np.concatenate([rhs, upper]),
        eps_abs=1e-5,
        eps_rel=1e-5,
        polishing=True,
        verbose=False,
    )
    x = solver.solve(raise_error=False).x
    return np.einsum("nk,nkj->nj", x[6:].reshape(-1, 4), edges)


def time_per_call(fn, problems, repeats: int = 3) -> float:
    """Best-of-repeats mean CPU seconds per call.

    CPU time of this process (``time.process_time``), not wall time: on a shared machine
    wall time also counts the time other processes hold the core; the minimum over
    repeats filters the rest (cache and frequency noise).
    """
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        for prob in problems:
            fn(prob)
        best = min(best, (time.process_time() - t0) / len(problems))
    return best


def wrench_error(forces: np.ndarray, ref: np.ndarray, problem) -> float:
    """Max |difference| of the total contact wrench (force N, moment N m about the COM)."""
    state, _, points, _, _ = problem
    lever = points - state.position_m
    diff = forces - ref
    return float(max(np.abs(diff.sum(0)).max(), np.abs(np.cross(lever, diff).sum(0)).max()))


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level prints (OSQP's polish reports bypass its verbose flag)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)


def load_previous(rev: str):
    """ContactQp and the srb_sim module of git revision ``rev``, or None if unavailable.

    The revision's srb_env/sim modules of the QP step are executed as a private package
    ``srb_prev`` (its imports rewritten to it), so both implementations run side by side
    in this process on the same problems; srb_env.spatial is shared. Modules the revision
    does not have (the QP was one module before the split) are skipped.
    """
    root = Path(__file__).resolve().parents[1]
    names = (  # dependency order
        "rigid_body",
        "friction_geometry",
        "contact_qp_kernels",
        "osqp_stance_solver",
        "contact_qp",
        "srb_sim",
    )
    sources: dict[str, str] = {}
    for name in names:
        try:
            sources[name] = subprocess.run(
                ["git", "show", f"{rev}:srb_env/sim/{name}.py"],
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        except (OSError, subprocess.CalledProcessError):
            continue
    if "contact_qp" not in sources or "srb_sim" not in sources:
        return None
    # Real files (not exec'd strings): numba's on-disk cache needs a source file.
    folder = Path(tempfile.mkdtemp(prefix="qp_step_prev_")) / "srb_prev"
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    for name, source in sources.items():
        (folder / f"{name}.py").write_text(source.replace("srb_env.sim.", "srb_prev."))
    sys.path.insert(0, str(folder.parent))
    contact_qp = importlib.import_module("srb_prev.contact_qp")
    return contact_qp.ContactQp, importlib.import_module("srb_prev.srb_sim")


def time_closed_loop(make_sim, pd_law, n_steps: int, repeats: int = 3) -> tuple[float, float]:
    """Best-of-repeats seconds per QP step: (PD law + SrbSimulator.step, step alone)."""
    best_loop = best_step = np.inf
    for _ in range(repeats):
        sim = make_sim()
        step_time = [0.0]
        plain_step = sim.step

        def timed_step(*args, plain_step=plain_step, step_time=step_time):
            t0 = time.process_time()
            out = plain_step(*args)
            step_time[0] += time.process_time() - t0
            return out

        sim.step = timed_step
        t0 = time.process_time()
        run_closed_loop(sim, n_steps, pd_law)
        best_loop = min(best_loop, (time.process_time() - t0) / n_steps)
        best_step = min(best_step, step_time[0] / n_steps)
    return best_loop, best_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=5, help="timing runs, best kept")
    parser.add_argument(
        "--previous",
        default=PREVIOUS_REV,
        help="git revision whose srb_env/sim is timed alongside ('' to skip)",
    )
    args = parser.parse_args()
    with quiet_stdout():
        problems = record_problems(args.steps)
    base = ContactQpSettings()
    refs = [reference_forces(p) for p in problems]
    weight = BODY.mass_kg * STANDARD_GRAVITY
    previous = load_previous(args.previous) if args.previous else None

    print(f"{len(problems)} QP problems recorded from a 120 Hz closed loop (stance switches)")
    print("errors against a BVLS reference, in units of m g, max over the run: total contact")
    print("wrench (force N, moment N m) and single point forces (also their median)")
    header = f"{'settings':64s} {'us/step':>8s} {'iters':>6s} {'max it':>6s} {'fallbk':>6s}"
    print(f"{header} {'wrench err':>10s} {'point err':>10s} {'median':>8s}")
    candidates = {
        DEFAULT_NAME: lambda: ContactQp(BODY, base),
        "no refine: eps 1e-2 + polish, retry at 1e-6": lambda: ContactQp(
            BODY, ContactQpSettings(refine_eps=None)
        ),
        "polish, retry at 1e-5": lambda: ContactQp(BODY, ContactQpSettings(retry_eps=1e-5)),
        "polish, no refine, no retry": lambda: ContactQp(
            BODY, ContactQpSettings(refine_eps=None, retry_eps=None)
        ),
        "eps 1e-3 + polish, retry at 1e-6": lambda: ContactQp(
            BODY, ContactQpSettings(eps_abs=1e-3, eps_rel=1e-3)
        ),
        "check every 2": lambda: ContactQp(BODY, ContactQpSettings(check_termination=2)),
        "OSQP Ruiz scaling (10 passes)": lambda: ContactQp(BODY, ContactQpSettings(scaling=10)),
        "ADMM only (no polish), eps 1e-3": lambda: ContactQp(
            BODY, ContactQpSettings(eps_abs=1e-3, eps_rel=1e-3, polishing=False)
        ),
        "ADMM only (no polish), eps 1e-5": lambda: ContactQp(
            BODY, ContactQpSettings(eps_abs=1e-5, eps_rel=1e-5, polishing=False)
        ),
    }
    if previous is not None:
        candidates[f"previous ContactQp ({args.previous}), its default"] = lambda: previous[0](BODY)
    # Timed round-robin, best of `repeats` each: other load on the machine then hits all
    # candidates alike instead of whichever runs during a burst.
    timings = dict.fromkeys(candidates, np.inf)
    with quiet_stdout():
        for _ in range(args.repeats):
            for name, make in candidates.items():
                qp = make()
                t = time_per_call(lambda p, qp=qp: qp.solve(*p), problems, 1)
                timings[name] = min(timings[name], t)
    for name, make in candidates.items():
        with quiet_stdout():
            qp = make()
            sols = [qp.solve(*p) for p in problems]  # sequential: warm starts as in use
        t = timings[name]
        err = max(
            wrench_error(q.forces_n, r, p) for q, r, p in zip(sols, refs, problems, strict=True)
        )
        point_errs = [np.abs(q.forces_n - r).max() for q, r in zip(sols, refs, strict=True)]
        iters = [q.iterations for q in sols]
        row = f"{name:64s} {t * 1e6:8.1f} {np.mean(iters):6.1f} {max(iters):6d}"
        fallbacks = sum(q.fallback for q in sols)
        row = f"{row} {fallbacks:6d} {err / weight:10.1e} {max(point_errs) / weight:10.1e}"
        print(f"{row} {np.median(point_errs) / weight:8.1e}")

    subset = problems[:: max(1, len(problems) // 100)]
    with quiet_stdout():
        t_naive = time_per_call(
            lambda p: naive_solve(p, base.friction_mu, base.weight_acc, base.weight_lambda),
            subset,
            1,
        )
        naive_err = max(
            wrench_error(naive_solve(p, 1.0, 1e4, 1e-4), reference_forces(p), p) for p in subset
        )
    print(f"{'naive: (qdd, lambda) rebuilt + set up per step':64s} {t_naive * 1e6:8.1f}", end="")
    print(f" {'':6s} {'':6s} {'':6s} {naive_err / weight:10.1e}")
    t_ours = timings[DEFAULT_NAME]
    print(f"ContactQp (default) is {t_naive / t_ours:.1f}x faster than the naive baseline", end="")
    if previous is not None:
        t_prev = timings[f"previous ContactQp ({args.previous}), its default"]
        print(f" and {t_prev / t_ours:.1f}x faster than the previous one", end="")
    print()

    print("closed loop, per 120 Hz step: PD law + SrbSimulator.step (step alone)")
    loops = {"this revision": (SrbSimulator, desired_acceleration)}
    if previous is not None:
        loops[f"previous ({args.previous})"] = (
            previous[1].SrbSimulator,
            previous[1].desired_acceleration,
        )
    loop_times = dict.fromkeys(loops, (np.inf, np.inf))
    with quiet_stdout():
        for _ in range(args.repeats):
            for name, (simulator, pd_law) in loops.items():
                t_loop, t_step = time_closed_loop(
                    lambda simulator=simulator: simulator(
                        BODY, RigidBodyState(position_m=START.copy())
                    ),
                    pd_law,
                    len(problems),
                    1,
                )
                best_loop, best_step = loop_times[name]
                loop_times[name] = (min(best_loop, t_loop), min(best_step, t_step))
    for name, (t_loop, t_step) in loop_times.items():
        print(f"  {name:28s} {t_loop * 1e6:7.1f} us ({t_step * 1e6:.1f} us)")


if __name__ == "__main__":
    main()
