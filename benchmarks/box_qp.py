"""Time the compiled box-QP solver against the present OSQP path on the recorded corpus.

The corpus (tests/data/contact_qp_corpus.npz, written by benchmarks/record_qp_corpus.py)
holds 1877 contact QPs from real rollouts, in windows of consecutive QP steps. In the same
run, each timed as CPU time of the process (``time.process_time``), best of ``--repeats``
round-robin passes (the machine is shared):

* ``ContactQp.solve`` (OSQP, default settings) replayed on the recorded inputs in order,
  restarted cold at each window's start: the present path, Python glue included;
* the box path's whole QP step, ``solve_box_contact``
  (:mod:`srb_env.sim.box_stance_solver`: the free acceleration, the stance cache, A's
  angular rows, :func:`solve_box_qp` warm started from the last bound state of the same
  set of active points, the outputs), in one compiled loop over the same inputs: what
  ``ContactQp`` with ``solver="box"`` and the compiled policy step run;
* :func:`solve_box_qp` alone in a compiled loop (cold and warm), and called from Python
  once per problem (specialised, so without numba's type dispatch).

Printed: microseconds per QP, the ratios, the iteration statistics, and the total-wrench
difference between the two paths relative to m g.

    PYTHONPATH=. .venv/bin/python benchmarks/box_qp.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import specialise
from srb_env.npz_file import load_npz
from srb_env.sim.box_qp import BoxQp, BoxQpSettings, BoxQpStatus, solve_box_qp
from srb_env.sim.box_stance_solver import BoxContactSettings, BoxStanceCache, solve_box_contact
from srb_env.sim.contact_qp import ContactQp, ContactQpSettings
from srb_env.sim.contact_qp_kernels import ContactProblem
from srb_env.sim.rigid_body import BodyRecord, RigidBodyParams, RigidBodyState, StateRecord

CORPUS = Path(__file__).resolve().parents[1] / "tests" / "data" / "contact_qp_corpus.npz"


def load_corpus() -> dict[str, np.ndarray]:
    _, arrays = load_npz(CORPUS, "contact_qp_corpus", 1)
    return arrays


def window_starts(data: dict) -> np.ndarray:
    """(P,) True where a window of consecutive QP steps starts."""
    seg = data["segment"]
    return np.concatenate([[True], seg[1:] != seg[:-1]])


def replay_contact_qp(data: dict, solver: str = "osqp") -> tuple[float, list]:
    """Seconds (CPU) for ContactQp.solve (``solver``) over the corpus, and its solutions."""
    qps: dict[tuple, ContactQp] = {}
    args = []
    for i in range(len(data["n_var"])):
        key = (float(data["mass_kg"][i]), data["inertia_body_kgm2"][i].tobytes())
        if key not in qps:
            params = RigidBodyParams(
                float(data["mass_kg"][i]), data["inertia_body_kgm2"][i], data["gravity_mps2"][i]
            )
            qps[key] = ContactQp(
                params, ContactQpSettings(friction_mu=data["friction_mu"][i], solver=solver)
            )
        state = RigidBodyState(
            data["position_m"][i],
            data["rotation"][i],
            data["linear_velocity_mps"][i],
            data["angular_velocity_radps"][i],
        )
        args.append(
            (
                qps[key],
                state,
                data["qdd_des"][i],
                data["points_m"][i],
                data["active"][i],
                data["normals"][i],
                data["external_wrench"][i],
            )
        )
    starts = window_starts(data)
    sols = []
    t0 = time.process_time()
    for i, (qp, *inputs) in enumerate(args):
        if starts[i]:
            qp.reset()
        sols.append(qp.solve(*inputs))
    return time.process_time() - t0, sols


class CorpusBodies(NamedTuple):
    """Per problem (P,): the body and the QP's constants (inertia (P, 3, 3))."""

    mass_kg: np.ndarray
    gravity_mps2: np.ndarray
    inertia_body_kgm2: np.ndarray
    inertia_body_inv: np.ndarray
    friction_mu: np.ndarray
    reg: np.ndarray


@njit(cache=True)
def box_contact_steps(
    bodies: CorpusBodies,
    states: StateRecord,
    problems: ContactProblem,
    starts: np.ndarray,
    settings: BoxQpSettings,
) -> tuple[np.ndarray, np.ndarray]:
    """The box path's whole QP step (``solve_box_contact``: free acceleration, the stance
    cache, A's angular rows, the warm-started solve, the outputs) for every problem, the
    cache and warm starts restarted at each window's start: (P, 6) contact wrenches and
    (P,) iterations. ``states`` and ``problems`` hold the (P, ...) stacked fields."""
    n_prob = len(bodies.mass_kg)
    wrenches = np.zeros((n_prob, 6))
    iterations = np.zeros(n_prob, dtype=np.int64)
    n_points = problems.active.shape[1]
    cache = BoxStanceCache(
        np.zeros(n_points, dtype=np.bool_),
        np.full((n_points, 3), np.nan),
        np.full((n_points, 3), np.nan),
        np.zeros((12 + 3 * n_points, 4 * n_points)),
        np.zeros(1, dtype=np.int64),
        np.zeros((2**n_points, 4 * n_points), dtype=np.int8),
    )
    for i in range(n_prob):
        if starts[i]:  # another body or episode: cold, and the stance rebuilt
            cache.warm[:, :] = 0
            cache.points_m[:, :] = np.nan
        body = BodyRecord(
            bodies.mass_kg[i],
            bodies.gravity_mps2[i],
            bodies.inertia_body_kgm2[i],
            bodies.inertia_body_inv[i],
        )
        state = StateRecord(
            states.position_m[i],
            states.rotation[i],
            states.linear_velocity_mps[i],
            states.angular_velocity_radps[i],
        )
        problem = ContactProblem(
            problems.qdd_des[i],
            problems.points_m[i],
            problems.active[i],
            problems.normals[i],
            problems.external_wrench[i],
        )
        constants = BoxContactSettings(bodies.friction_mu[i], bodies.reg[i], settings, np.inf)
        outputs, _, _, used = solve_box_contact(body, state, problem, constants, cache)
        iterations[i] = used
        wrenches[i] = outputs[6:12]
    return wrenches, iterations


def contact_step_args(data: dict, settings: BoxQpSettings) -> tuple:
    inertia = np.ascontiguousarray(data["inertia_body_kgm2"])
    bodies = CorpusBodies(
        data["mass_kg"],
        data["gravity_mps2"],
        inertia,
        np.ascontiguousarray(np.linalg.inv(inertia)),
        data["friction_mu"],
        data["reg"],
    )
    states = StateRecord(*(np.ascontiguousarray(data[name]) for name in StateRecord._fields))
    problems = ContactProblem(
        *(np.ascontiguousarray(data[name]) for name in ContactProblem._fields)
    )
    return bodies, states, problems, window_starts(data), settings


@njit(cache=True)
def box_solves(
    acc_map: np.ndarray,
    free_acc: np.ndarray,
    qdd_des: np.ndarray,
    upper: np.ndarray,
    reg: np.ndarray,
    n_var: np.ndarray,
    warm_from_previous: np.ndarray,
    settings: BoxQpSettings,
) -> np.ndarray:
    """solve_box_qp on every recorded problem, warm started from the previous problem's
    bound state where ``warm_from_previous``; (P,) iterations."""
    iterations = np.zeros(len(n_var), dtype=np.int64)
    state = np.zeros(16, dtype=np.int8)
    for i in range(len(n_var)):
        n = n_var[i]
        warm = state[:n].copy() if warm_from_previous[i] else np.zeros(n, dtype=np.int8)
        problem = BoxQp(
            np.ascontiguousarray(acc_map[i, :, :n]), free_acc[i], qdd_des[i], upper[i, :n], reg[i]
        )
        res = solve_box_qp(problem, warm, settings)
        state[:n] = res.bound_state
        iterations[i] = res.iterations
    return iterations


def best_time(run, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.process_time()
        run()
        best = min(best, time.process_time() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timing passes, best kept")
    args = parser.parse_args()
    data = load_corpus()
    n_prob = len(data["n_var"])
    settings = BoxQpSettings()
    starts = window_starts(data)
    same_stance = np.concatenate([[False], np.all(data["active"][1:] == data["active"][:-1], 1)])
    warm_flags = same_stance & ~starts
    cold_flags = np.zeros(n_prob, dtype=bool)
    solve_args = (
        data["acc_map"],
        data["free_acc"],
        data["qdd_des"],
        data["upper"],
        data["reg"],
        data["n_var"].astype(np.int64),
    )
    step_args = contact_step_args(data, settings)
    problems = [
        BoxQp(
            np.ascontiguousarray(data["acc_map"][i][:, : data["n_var"][i]]),
            data["free_acc"][i],
            data["qdd_des"][i],
            data["upper"][i][: data["n_var"][i]],
            float(data["reg"][i]),
        )
        for i in range(n_prob)
    ]
    colds = [np.zeros(len(p.upper), np.int8) for p in problems]
    solve = specialise(solve_box_qp, problems[0], colds[0], settings)
    # Compile (or load from numba's cache) outside the timings.
    box_wrenches, step_iters = box_contact_steps(*step_args)
    cold_iters = box_solves(*solve_args, cold_flags, settings)
    warm_iters = box_solves(*solve_args, warm_flags, settings)
    statuses = {solve(p, s, settings).status for p, s in zip(problems, colds, strict=True)}

    replay_contact_qp(data, "box")  # compile outside the timings
    times = dict.fromkeys(("osqp", "box_qp", "step", "cold", "warm", "python"), np.inf)
    for _ in range(args.repeats):
        t_osqp, sols = replay_contact_qp(data)
        times["osqp"] = min(times["osqp"], t_osqp)
        t_box, box_sols = replay_contact_qp(data, "box")
        times["box_qp"] = min(times["box_qp"], t_box)
        times["step"] = min(times["step"], best_time(lambda: box_contact_steps(*step_args), 1))
        times["cold"] = min(
            times["cold"], best_time(lambda: box_solves(*solve_args, cold_flags, settings), 1)
        )
        times["warm"] = min(
            times["warm"], best_time(lambda: box_solves(*solve_args, warm_flags, settings), 1)
        )

        def from_python():
            for p, s in zip(problems, colds, strict=True):
                solve(p, s, settings)

        times["python"] = min(times["python"], best_time(from_python, 1))
    per = {name: t / n_prob * 1e6 for name, t in times.items()}

    weight = data["mass_kg"] * data["gravity_mps2"]
    osqp_wrench = np.array([s.contact_wrench for s in sols])
    diff = np.abs(osqp_wrench - box_wrenches).max(axis=1) / weight
    osqp_iters = np.array([s.iterations for s in sols])
    print(f"{n_prob} recorded contact QPs ({np.sum(data['n_var'] == 8)} single stance, ", end="")
    print(f"{np.sum(data['n_var'] == 16)} double), CPU time per QP, best of {args.repeats}")
    print(f"  ContactQp.solve (OSQP, Python glue included)        {per['osqp']:7.2f} us")
    print(f"  ContactQp.solve (solver='box', Python glue)         {per['box_qp']:7.2f} us", end="")
    print(f"   {per['osqp'] / per['box_qp']:5.1f}x")
    print(f"  box QP step compiled (data + solve + outputs, warm) {per['step']:7.2f} us", end="")
    print(f"   {per['osqp'] / per['step']:5.1f}x faster")
    print(f"  solve_box_qp alone, compiled loop, cold             {per['cold']:7.2f} us", end="")
    print(f"   {per['osqp'] / per['cold']:5.1f}x")
    print(f"  solve_box_qp alone, compiled loop, warm             {per['warm']:7.2f} us", end="")
    print(f"   {per['osqp'] / per['warm']:5.1f}x")
    print(f"  solve_box_qp from Python (specialised), cold        {per['python']:7.2f} us", end="")
    print(f"   {per['osqp'] / per['python']:5.1f}x")
    print("iterations (box: Cholesky factorisations; OSQP: ADMM iterations, all stages)")
    print(f"  box cold   mean {cold_iters.mean():5.2f}  max {cold_iters.max()}")
    print(f"  box warm   mean {warm_iters[warm_flags].mean():5.2f}  max ", end="")
    print(
        f"{warm_iters[warm_flags].max()}  (the {warm_flags.sum()} problems that follow one of ",
        end="",
    )
    print(f"the same stance; cold there: mean {cold_iters[warm_flags].mean():.2f})")
    print(f"  box step   mean {step_iters.mean():5.2f}  max {step_iters.max()}  (warm per stance)")
    print(f"  OSQP       mean {osqp_iters.mean():5.2f}  max {osqp_iters.max()}")
    print(f"box statuses: {sorted(BoxQpStatus(s).name for s in statuses)}")
    print("total contact wrench, box step - ContactQp.solve replay, / m g:", end="")
    print(f" median {np.median(diff):.1e}, p99 {np.percentile(diff, 99):.1e}, max {diff.max():.1e}")
    box_wrench = np.array([s.contact_wrench for s in box_sols])
    same = np.abs(box_wrench - box_wrenches).max() / weight.min()
    print(f"ContactQp.solve (box) - compiled loop, total contact wrench / m g: max {same:.1e}")


if __name__ == "__main__":
    main()
