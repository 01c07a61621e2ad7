"""Time the contact-QP simulation step and justify the OSQP settings by measurement.

Records the QP problems met by a closed-loop SRB run (swaying over alternating double and
single stance on a slope, 120 Hz), replays them through ContactQp for several OSQP
settings and through a naive baseline (the original qdd + lambda formulation, rebuilt
with scipy.sparse and set up in OSQP every step), and prints per-step time, the ratio,
mean OSQP iterations, fallbacks, and the force error against a BVLS reference.

    .venv/bin/python benchmarks/qp_step.py [--steps 600]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

import numpy as np
import osqp
import scipy.optimize
import scipy.sparse as sp

from srb_env.sim.contact_qp import (
    ContactQp,
    ContactQpSettings,
    contact_wrench_map,
    friction_pyramid,
)
from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState, bias_wrench, mass_matrix
from srb_env.sim.srb_sim import SrbSimulator, desired_acceleration
from srb_env.sim.terrain import SlopeTerrain
from srb_env.spatial import so3_exp

DT = 1 / 120
START = np.array([0.0, 0.0, 0.9])
BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
FOOT = np.array([[0.12, 0.1], [-0.12, 0.1], [0.12, -0.1], [-0.12, -0.1]])


def record_problems(n_steps: int) -> list[tuple]:
    """(state, qdd_des, points, active, normals) met by a closed-loop run."""
    terrain = SlopeTerrain(angle_deg=8.0, uphill_yaw_deg=20.0)
    points = np.column_stack([FOOT, terrain.height_m(FOOT)])
    normals = terrain.normal(FOOT)
    start = RigidBodyState(position_m=np.array([0.0, 0.0, 0.9]))
    sim = SrbSimulator(
        BODY, start, ContactQpSettings(eps_abs=1e-7, eps_rel=1e-7, polishing=True, max_iter=4000)
    )
    left, right = np.array([True, True, False, False]), np.array([False, False, True, True])
    problems = []
    for k in range(n_steps):
        t = k * DT
        phase = (t % 1.2) / 1.2  # double, left, double, right stance
        active = [np.ones(4, bool), left, np.ones(4, bool), right][int(phase * 4)]
        sway = np.array(
            [0.03 * np.sin(2 * np.pi * t / 1.2), 0.06 * np.sin(2 * np.pi * t / 1.2 * 0.5), 0.9]
        )
        ref_rot = so3_exp(np.array([0.0, 0.05 * np.sin(3 * t), 0.2 * np.sin(t)]))
        qdd = desired_acceleration(sim.state, sway, ref_rot, np.zeros(6))
        problems.append((sim.state.copy(), qdd, points, active, normals))
        sim.step(qdd, points, active, normals, DT)
    return problems


def reference_forces(problem, mu: float, ratio: float) -> np.ndarray:
    """Forces of the same QP solved by scipy's bounded least squares (BVLS) to 1e-12."""
    state, qdd, points, active, normals = problem
    minv = np.linalg.inv(mass_matrix(BODY, state.rotation))
    edges = friction_pyramid(normals, mu) * np.repeat(active, 1)[:, None, None]
    a = minv @ contact_wrench_map(state.position_m, points, edges)
    c = minv @ -bias_wrench(BODY, state)
    n = a.shape[1]
    res = scipy.optimize.lsq_linear(
        np.vstack([a, ratio * np.eye(n)]),
        np.concatenate([qdd - c, np.zeros(n)]),
        bounds=(0.0, np.inf),
        method="bvls",
        tol=1e-12,
    )
    return np.einsum("nk,nkj->nj", res.x.reshape(-1, 4), edges)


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
    """Best-of-repeats mean seconds per call (the minimum filters scheduler noise)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for prob in problems:
            fn(prob)
        best = min(best, (time.perf_counter() - t0) / len(problems))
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    args = parser.parse_args()
    with quiet_stdout():
        problems = record_problems(args.steps)
    base = ContactQpSettings()
    ratio = np.sqrt(base.weight_lambda / base.weight_acc)
    refs = [reference_forces(p, base.friction_mu, ratio) for p in problems]
    weight = BODY.mass_kg * 9.80665

    print(f"{len(problems)} QP problems recorded from a 120 Hz closed loop (stance switches)")
    print("wrench error: max |G lambda - reference| over the run, in units of m g")
    header = f"{'settings':46s} {'us/step':>8s} {'iters':>6s} {'max it':>6s} {'fallbk':>6s}"
    print(f"{header} {'wrench err':>10s}")
    candidates = {
        "default: eps 1e-5, check every 5, max_iter 1000": base,
        "eps 1e-3": ContactQpSettings(eps_abs=1e-3, eps_rel=1e-3),
        "eps 1e-4": ContactQpSettings(eps_abs=1e-4, eps_rel=1e-4),
        "eps 1e-4, polishing": ContactQpSettings(eps_abs=1e-4, eps_rel=1e-4, polishing=True),
        "eps 1e-5, polishing": ContactQpSettings(polishing=True),
        "eps 1e-5, check every 25 (OSQP default)": ContactQpSettings(check_termination=25),
        "eps 1e-5, max_iter 200": ContactQpSettings(max_iter=200),
    }
    timings = {}
    for name, settings in candidates.items():
        with quiet_stdout():
            qp = ContactQp(BODY, settings)
            sols = [qp.solve(*p) for p in problems]  # sequential: warm starts as in use
            qp = ContactQp(BODY, settings)
            t = time_per_call(lambda p, qp=qp: qp.solve(*p), problems)
        err = max(
            wrench_error(q.forces_n, r, p) for q, r, p in zip(sols, refs, problems, strict=True)
        )
        iters = [q.iterations for q in sols]
        timings[name] = t
        row = f"{name:46s} {t * 1e6:8.1f} {np.mean(iters):6.1f} {max(iters):6d}"
        print(f"{row} {sum(q.fallback for q in sols):6d} {err / weight:10.1e}")

    subset = problems[:: max(1, len(problems) // 100)]
    with quiet_stdout():
        t_naive = time_per_call(
            lambda p: naive_solve(p, base.friction_mu, base.weight_acc, base.weight_lambda),
            subset,
            1,
        )
        naive_err = max(
            wrench_error(naive_solve(p, 1.0, 1e4, 1e-4), reference_forces(p, 1.0, ratio), p)
            for p in subset
        )
    print(f"{'naive: (qdd, lambda) rebuilt + set up per step':46s} {t_naive * 1e6:8.1f}", end="")
    print(f" {'':6s} {'':6s} {'':6s} {naive_err / weight:10.1e}")
    t_ours = timings["default: eps 1e-5, check every 5, max_iter 1000"]
    print(f"ContactQp (default) is {t_naive / t_ours:.1f}x faster than the naive baseline")

    sim = SrbSimulator(BODY, problems[0][0])
    points, normals = problems[0][2], problems[0][4]
    schedule = [p[3] for p in problems]

    def closed_loop(_):
        for active in schedule:
            qdd = desired_acceleration(sim.state, START, np.eye(3), np.zeros(6))
            sim.step(qdd, points, active, normals, DT)

    t_loop = time_per_call(closed_loop, [None]) / len(schedule)
    print(f"closed loop, per 120 Hz step (PD law + SrbSimulator.step): {t_loop * 1e6:.1f} us")


if __name__ == "__main__":
    main()
