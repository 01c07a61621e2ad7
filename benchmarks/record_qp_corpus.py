"""Record a corpus of the contact QPs that real rollouts solve, with OSQP's answers.

Runs the walk, run and jump envs (shipped policies and random actions) on flat ground,
height fields (amplitude 0.1-0.3 m), slopes and stairs, with and without pushes (up to
1500 N), and captures every contact QP ``ContactQp.solve`` is given, from the outside:
``ContactQp.solve`` is wrapped to copy its inputs and read OSQP's solution after the call,
and each stance's OSQP handle is wrapped to count its ``solve`` calls (more than one: the
cold retry, refine or retry stages ran, i.e. a hard case). The QP in the edge weights,
``min ||A x + c - qdd_des||^2 + r ||x||^2, 0 <= x``, is recomputed from the inputs with
the rigid-body and pyramid functions (``A = M^-1 G``, ``c = M^-1 (w_ext - b)``) and checked
against OSQP's reported acceleration.

From every scenario it keeps windows of consecutive QPs (so warm starts can be replayed)
around stance switches, pushes and hard cases, plus random windows, and writes
``tests/data/contact_qp_corpus.npz`` (a versioned npz, arrays only; ``load_corpus`` in
tests/test_box_qp.py reads it). Problems are padded to 4 points / 16 variables.

    PYTHONPATH=. .venv/bin/python benchmarks/record_qp_corpus.py [--policy-steps 250]

This reads ContactQp's private ``_solver``, ``_solvers`` and ``_stance.scale`` and the
stance solvers' private ``_ext`` (OSQP's extension handle: the scaled solution z, the
scales d, ``lambda = d max(z, 0)``, the polish status): update it with ContactQp and
srb_env/sim/osqp_stance_solver.py.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import srb_env  # noqa: F401  (registers the envs)
from srb_env.npz_file import save_npz
from srb_env.sim.contact_qp import ContactQp
from srb_env.sim.friction_geometry import EDGES_PER_POINT, friction_pyramid
from srb_env.sim.osqp_stance_solver import POLISH_SUCCESS, OsqpStanceSolver
from srb_env.sim.rigid_body import RigidBodyState, bias_wrench, mass_matrix
from tests.qp_oracles import contact_wrench_map
from trainers.policy import Policy

CORPUS_KIND = "contact_qp_corpus"
CORPUS_VERSION = 1
OUT = Path(__file__).resolve().parents[1] / "tests" / "data" / "contact_qp_corpus.npz"
MAX_POINTS = 4
MAX_VARS = EDGES_PER_POINT * MAX_POINTS

_HF = "heightfield"
#: (env id, policy name or "random", terrain, pushes or None).
SCENARIOS = [
    ("SRBTrack-Walk-v0", "walk", {"kind": "flat"}, None),
    ("SRBTrack-Walk-v0", "walk", {"kind": _HF, "amplitude_m": 0.1}, None),
    ("SRBTrack-Walk-v0", "walk", {"kind": _HF, "amplitude_m": 0.3}, None),
    ("SRBTrack-Walk-v0", "walk", {"kind": "slope", "angle_deg": 10.0}, None),
    ("SRBTrack-Walk-v0", "walk", {"kind": "stairs", "rise_m": 0.1}, None),
    ("SRBTrack-Walk-v0", "walk", {"kind": "flat"}, {"force_n": 300.0, "interval_s": 1.0}),
    ("SRBTrack-Walk-v0", "walk_push", {"kind": _HF, "amplitude_m": 0.2}, {"force_n": 1500.0}),
    ("SRBTrack-Run-v0", "run", {"kind": "flat"}, None),
    ("SRBTrack-Run-v0", "run", {"kind": _HF, "amplitude_m": 0.2}, None),
    ("SRBTrack-Run-v0", "run", {"kind": "slope", "angle_deg": -8.0}, None),
    ("SRBTrack-Run-v0", "run", {"kind": "flat"}, {"force_n": 1000.0, "interval_s": 1.0}),
    ("SRBTrack-Jump-v0", "jump", {"kind": "flat"}, None),
    ("SRBTrack-Jump-v0", "jump", {"kind": _HF, "amplitude_m": 0.1}, None),
    ("SRBTrack-Jump-v0", "jump", {"kind": "stairs", "rise_m": 0.05}, None),
    ("SRBTrack-Jump-v0", "jump", {"kind": "flat"}, {"force_n": 1500.0, "interval_s": 1.0}),
    ("SRBTrack-Walk-v0", "random", {"kind": "flat"}, None),
    ("SRBTrack-Run-v0", "random", {"kind": _HF, "amplitude_m": 0.3}, None),
    ("SRBTrack-Jump-v0", "random", {"kind": "slope", "angle_deg": 10.0}, {"force_n": 500.0}),
]


class _CountingHandle:
    """An OSQP extension handle whose ``solve`` calls are counted; all else forwarded."""

    def __init__(self, ext):
        self._ext = ext
        self.solves = 0

    def solve(self):
        self.solves += 1
        return self._ext.solve()

    def __getattr__(self, name):
        return getattr(self._ext, name)


class QpRecorder:
    """Wraps ContactQp.solve and the stance solvers' OSQP handles while installed."""

    def __init__(self):
        self.calls: list[dict[str, np.ndarray]] = []

    def install(self) -> None:
        stance_init = OsqpStanceSolver.__init__
        solve = ContactQp.solve
        recorder = self

        def counting_init(solver, *args, **kwargs):
            stance_init(solver, *args, **kwargs)
            solver._ext = _CountingHandle(solver._ext)

        def recording_solve(qp, state, qdd_des, points_m, active, normals, wrench=None):
            for solver in qp._solvers.values():
                solver._ext.solves = 0
            inputs = {
                "position_m": state.position_m.copy(),
                "rotation": state.rotation.copy(),
                "linear_velocity_mps": state.linear_velocity_mps.copy(),
                "angular_velocity_radps": state.angular_velocity_radps.copy(),
                "qdd_des": np.array(qdd_des, dtype=float),
                "points_m": np.array(points_m, dtype=float),
                "active": np.array(active, dtype=bool),
                "normals": np.array(normals, dtype=float),
                "external_wrench": np.zeros(6) if wrench is None else np.array(wrench, float),
            }
            sol = solve(qp, state, qdd_des, points_m, active, normals, wrench)
            if qp._solver is not None:
                recorder.calls.append(recorder._record(qp, inputs, sol))
            return sol

        self._restore = (stance_init, solve)
        OsqpStanceSolver.__init__ = counting_init
        ContactQp.solve = recording_solve

    def uninstall(self) -> None:
        OsqpStanceSolver.__init__, ContactQp.solve = self._restore

    @staticmethod
    def _record(qp: ContactQp, inputs: dict, sol) -> dict[str, np.ndarray]:
        params, settings = qp.params, qp.settings
        active = inputs["active"]
        n_var = EDGES_PER_POINT * int(active.sum())
        normals = inputs["normals"][active]
        normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
        edges = friction_pyramid(normals, settings.friction_mu)
        state = qp_state(inputs)
        minv = np.linalg.inv(mass_matrix(params, state.rotation))
        grasp = contact_wrench_map(state.position_m, inputs["points_m"][active], edges)
        acc_map = minv @ grasp
        free_acc = minv @ (inputs["external_wrench"] - bias_wrench(params, state))
        ext = qp._solver._ext
        weights = np.maximum(ext.solution.x[:n_var], 0.0) * qp._stance.scale
        # Self-check of the recomputed problem against what OSQP's path reported.
        np.testing.assert_allclose(acc_map @ weights + free_acc, sol.acceleration, atol=1e-8)
        pad = MAX_VARS - n_var
        return {
            **inputs,
            "mass_kg": np.float64(params.mass_kg),
            "inertia_body_kgm2": np.array(params.inertia_body_kgm2),
            "gravity_mps2": np.float64(params.gravity_mps2),
            "friction_mu": np.float64(settings.friction_mu),
            "reg": np.float64(settings.weight_lambda / settings.weight_acc),
            "n_var": np.int8(n_var),
            "acc_map": np.pad(acc_map, ((0, 0), (0, pad))),
            "free_acc": free_acc,
            "upper": np.pad(np.full(n_var, np.inf), (0, pad)),
            "edges": np.pad(edges.reshape(-1, 3), ((0, pad), (0, 0))),
            "osqp_weights": np.pad(weights, (0, pad)),
            "osqp_acceleration": sol.acceleration.copy(),
            "osqp_contact_wrench": sol.contact_wrench.copy(),
            "osqp_forces_n": sol.forces_n.copy(),
            "osqp_outcome": np.array(sol.outcome.value),
            "osqp_iterations": np.int32(sol.iterations),
            "osqp_solves": np.int8(ext.solves),
            "osqp_polished": np.bool_(ext.info.status_polish == POLISH_SUCCESS),
        }


def qp_state(inputs: dict) -> RigidBodyState:
    """The recorded body state as a RigidBodyState."""
    return RigidBodyState(
        inputs["position_m"],
        inputs["rotation"],
        inputs["linear_velocity_mps"],
        inputs["angular_velocity_radps"],
    )


def run_scenario(
    env_id: str, policy_name: str, terrain: dict, pushes: dict | None, steps: int, seed: int
) -> tuple[list[dict], np.ndarray]:
    """Every non-empty QP of ``steps`` policy steps, and each one's global call index (the
    QP steps of all calls, contact-free ones included, so gaps mark breaks in sequence)."""
    rng = np.random.default_rng(seed)
    policy = None if policy_name == "random" else Policy.load(policy_name)
    kwargs = {"terrain": terrain, "pushes": pushes}
    if policy is not None:
        env_id, kwargs = policy.env_for(env_id, kwargs)
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(seed)
    recorder = QpRecorder()
    recorder.install()
    index: list[int] = []
    try:
        obs, _ = env.reset(seed=seed)
        qp_steps = 0
        for _ in range(steps):
            n_before = len(recorder.calls)
            if policy is None:
                action = env.action_space.sample()
            else:
                action = policy(obs, env.action_space.shape[0])
            obs, _, terminated, truncated, _ = env.step(action)
            per_step = 2  # sim_hz / policy_hz of every env here
            new = len(recorder.calls) - n_before
            # Contact-free QP steps are not recorded; they break a sequence like a reset.
            index.extend(range(qp_steps + per_step - new, qp_steps + per_step))
            qp_steps += per_step
            if terminated or truncated:
                obs, _ = env.reset(seed=int(rng.integers(1 << 31)))
                qp_steps += 10  # a reset breaks the sequence
    finally:
        recorder.uninstall()
        env.close()
    return recorder.calls, np.asarray(index)


def select_windows(calls: list[dict], index: np.ndarray, quota: int, seed: int) -> np.ndarray:
    """Indices (into ``calls``) of windows of consecutive QPs around hard cases (several
    OSQP solves or a failed polish: up to half the quota), stance switches (up to 3/4),
    pushes (up to 7/8), then random windows up to ``quota``."""
    rng = np.random.default_rng(seed)
    n = len(calls)
    hard = np.array([c["osqp_solves"] > 1 or not c["osqp_polished"] for c in calls])
    pushed = np.array([np.any(c["external_wrench"] != 0) for c in calls])
    switch = np.zeros(n, dtype=bool)
    for k in range(1, n):
        switch[k] = index[k] != index[k - 1] + 1 or np.any(
            calls[k]["active"] != calls[k - 1]["active"]
        )
    keep = np.zeros(n, dtype=bool)
    for found, share in ((hard, 4), (switch, 6), (pushed, 7)):
        for k in rng.permutation(np.flatnonzero(found)):
            if keep.sum() >= quota * share // 8:
                break
            keep[max(k - 3, 0) : k + 3] = True
    while keep.sum() < min(quota, n):
        start = int(rng.integers(0, max(n - 12, 1)))
        keep[start : start + 12] = True
    return np.flatnonzero(keep)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy-steps", type=int, default=250, help="per scenario")
    parser.add_argument("--quota", type=int, default=90, help="problems kept per scenario")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    rows: list[dict] = []
    scenario: list[int] = []
    new_segment: list[bool] = []
    names = []
    for s, (env_id, policy_name, terrain, pushes) in enumerate(SCENARIOS):
        name = f"{env_id} {policy_name} {terrain} pushes={pushes}"
        names.append(name)
        calls, index = run_scenario(env_id, policy_name, terrain, pushes, args.policy_steps, s)
        kept = select_windows(calls, index, args.quota, s)
        hard = sum(calls[k]["osqp_solves"] > 1 for k in kept)
        print(f"{name}: {len(calls)} QPs, kept {len(kept)} ({hard} with several OSQP solves)")
        for i, k in enumerate(kept):
            new_segment.append(i == 0 or index[k] != index[kept[i - 1]] + 1)
            rows.append(calls[k])
            scenario.append(s)
    arrays = {key: np.stack([row[key] for row in rows]) for key in rows[0]}
    arrays["scenario"] = np.asarray(scenario, dtype=np.int16)
    arrays["segment"] = np.cumsum(new_segment, dtype=np.int32) - 1
    meta = {
        "scenarios": names,
        "note": "recorded by benchmarks/record_qp_corpus.py; A, c recomputed from the "
        "inputs; osqp_* are ContactQp's outputs (default settings)",
    }
    save_npz(args.out, CORPUS_KIND, CORPUS_VERSION, meta, arrays)
    size_kb = args.out.stat().st_size / 1e3
    n_hard = int(np.sum(arrays["osqp_solves"] > 1))
    print(f"wrote {args.out}: {len(rows)} problems, {n_hard} hard, {size_kb:.0f} kB")


if __name__ == "__main__":
    main()
