"""Time the compiled box-QP solver against the present OSQP path on the recorded corpus.

The corpus (tests/data/contact_qp_corpus.npz, written by benchmarks/record_qp_corpus.py)
holds 1877 contact QPs from real rollouts, in windows of consecutive QP steps. In the same
run, each timed as CPU time of the process (``time.process_time``), best of ``--repeats``
round-robin passes (the machine is shared):

* ``ContactQp.solve`` (OSQP, default settings) replayed on the recorded inputs in order,
  restarted cold at each window's start: the present path, Python glue included;
* the box solver's whole QP step compiled, on the same inputs: the existing kernels
  (``free_acceleration``, ``stance_maps`` cached while the stance geometry is unchanged as
  in ContactQp, ``qp_data`` for A's angular rows), :func:`solve_box_qp` warm started from the
  last bound state of the same stance within the window, and ``contact_outputs``
  (acceleration, wrench, point forces) in one compiled loop: what a compiled env step
  would run;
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

import numpy as np
from numba import njit

from srb_env.compiled import specialise
from srb_env.npz_file import load_npz
from srb_env.sim.box_qp import BoxQp, BoxQpSettings, BoxQpStatus, solve_box_qp
from srb_env.sim.contact_qp import (
    ContactQp,
    ContactQpSettings,
    contact_outputs,
    free_acceleration,
    qp_data,
    same_active_geometry,
    stance_maps,
)
from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState

CORPUS = Path(__file__).resolve().parents[1] / "tests" / "data" / "contact_qp_corpus.npz"


def load_corpus() -> dict[str, np.ndarray]:
    _, arrays = load_npz(CORPUS, "contact_qp_corpus", 1)
    return arrays


def window_starts(data: dict) -> np.ndarray:
    """(P,) True where a window of consecutive QP steps starts."""
    seg = data["segment"]
    return np.concatenate([[True], seg[1:] != seg[:-1]])


def replay_contact_qp(data: dict) -> tuple[float, list]:
    """Seconds (CPU) for ContactQp.solve over the corpus, and its solutions."""
    qps: dict[tuple, ContactQp] = {}
    args = []
    for i in range(len(data["n_var"])):
        key = (float(data["mass_kg"][i]), data["inertia_body_kgm2"][i].tobytes())
        if key not in qps:
            params = RigidBodyParams(
                float(data["mass_kg"][i]), data["inertia_body_kgm2"][i], data["gravity_mps2"][i]
            )
            qps[key] = ContactQp(params, ContactQpSettings(friction_mu=data["friction_mu"][i]))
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


@njit(cache=True)
def box_contact_steps(
    mass_kg: np.ndarray,
    gravity_mps2: np.ndarray,
    inertia_body: np.ndarray,
    inertia_body_inv: np.ndarray,
    mu: np.ndarray,
    reg: np.ndarray,
    position_m: np.ndarray,
    rotation: np.ndarray,
    angular_velocity_radps: np.ndarray,
    wrench: np.ndarray,
    qdd_des: np.ndarray,
    points_m: np.ndarray,
    active: np.ndarray,
    normals: np.ndarray,
    starts: np.ndarray,
    settings: BoxQpSettings,
) -> tuple[np.ndarray, np.ndarray]:
    """The whole contact-QP step with the box solver for every problem: (P, 6) contact
    wrenches and (P,) iterations; warm started per stance (active flags) within a window."""
    n_prob = len(mass_kg)
    wrenches = np.zeros((n_prob, 6))
    iterations = np.zeros(n_prob, dtype=np.int64)
    free = np.empty(6)
    no_index = np.zeros(0, dtype=np.int64)
    no_values = np.zeros(1)
    last_mask = np.zeros((4, active.shape[1]), dtype=np.bool_)
    last_state = np.zeros((4, 16), dtype=np.int8)
    n_last = 0
    # The stance geometry's cache, as ContactQp keeps it (rebuilt when points or normals of
    # the active points change).
    maps = np.zeros((12 + 3 * active.shape[1], 0))
    key_active = np.zeros(active.shape[1], dtype=np.bool_)
    key_points = np.zeros(points_m.shape[1:])
    key_normals = np.zeros(normals.shape[1:])
    for i in range(n_prob):
        if starts[i]:
            n_last = 0
        free_acceleration(
            mass_kg[i],
            gravity_mps2[i],
            inertia_body[i],
            inertia_body_inv[i],
            rotation[i],
            angular_velocity_radps[i],
            wrench[i],
            free,
        )
        if starts[i] or not same_active_geometry(
            active[i], points_m[i], normals[i], key_active, key_points, key_normals
        ):
            maps = stance_maps(points_m[i], normals[i], active[i], mu[i], mass_kg[i])
            key_active[:] = active[i]
            key_points[:] = points_m[i]
            key_normals[:] = normals[i]
        n = maps.shape[1]
        scale = np.empty(n)
        lin = np.empty(n + 1)
        qp_data(
            inertia_body_inv[i],
            position_m[i],
            rotation[i],
            free,
            qdd_des[i],
            maps,
            no_index,
            no_index,
            reg[i],
            1.0,
            scale,
            no_values,
            lin,
        )
        slot = -1
        for s in range(n_last):
            if np.all(last_mask[s] == active[i]):
                slot = s
        warm = last_state[slot, :n].copy() if slot >= 0 else np.zeros(n, dtype=np.int8)
        problem = BoxQp(
            np.ascontiguousarray(maps[:6]), free, qdd_des[i], np.full(n, np.inf), reg[i]
        )
        res = solve_box_qp(problem, warm, settings)
        iterations[i] = res.iterations
        if slot < 0:
            slot = n_last % 4
            n_last = min(n_last + 1, 4)
            last_mask[slot] = active[i]
        last_state[slot, :n] = res.bound_state
        outputs, _ = contact_outputs(res.weights, np.ones(n), maps, free, position_m[i])
        wrenches[i] = outputs[6:12]
    return wrenches, iterations


def contact_step_args(data: dict, settings: BoxQpSettings) -> tuple:
    inv = np.linalg.inv(data["inertia_body_kgm2"])
    return (
        data["mass_kg"],
        data["gravity_mps2"],
        np.ascontiguousarray(data["inertia_body_kgm2"]),
        np.ascontiguousarray(inv),
        data["friction_mu"],
        data["reg"],
        data["position_m"],
        data["rotation"],
        data["angular_velocity_radps"],
        data["external_wrench"],
        data["qdd_des"],
        data["points_m"],
        data["active"],
        data["normals"],
        window_starts(data),
        settings,
    )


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

    times = dict.fromkeys(("osqp", "step", "cold", "warm", "python"), np.inf)
    for _ in range(args.repeats):
        t_osqp, sols = replay_contact_qp(data)
        times["osqp"] = min(times["osqp"], t_osqp)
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


if __name__ == "__main__":
    main()
