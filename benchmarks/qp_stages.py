"""How often the contact QP's refine and retry stages run, and whether they matter.

Runs ``SRBTrack-Walk-v0`` with random actions and with the shipped walk policy on flat
ground, a height field and a slope, pushed every 2 s, and records every QP problem the
env's simulator solves and which stages the OSQP driver ran for it
(``ContactQp.last_stance_solve``). Each episode's problems are then replayed in order
(warm starts as in use) through ``ContactQp`` with the default schedule and without the
refine stage, without the retry stage, and without both; a problem counts as *changed*
when its total contact wrench (force N, moment N m about the COM) differs from the
default's by more than ``--tol`` times m g. The error against a BVLS reference of the
problem (scipy, tol 1e-12) is reported over the problems where the default ran a stage.

    PYTHONPATH=. .venv/bin/python benchmarks/qp_stages.py [--steps 600] [--tol 1e-3]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import srb_env  # noqa: F401  (registers the envs)
from srb_env.sim.contact_qp import ContactQp, ContactQpSettings
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from tests.qp_oracles import bvls_reference

TERRAINS = {
    "flat": {"kind": "flat"},
    "heightfield": {"kind": "heightfield", "amplitude_m": 0.1},
    "slope 8 deg": {"kind": "slope", "angle_deg": 8.0},
}
PUSHES = {"force_n": 200.0, "duration_s": 0.2, "interval_s": 2.0}
#: The replayed variants: settings changes from the env's own QP settings.
VARIANTS = {
    "no refine": {"refine_eps": None},
    "no retry": {"retry_eps": None},
    "neither": {"refine_eps": None, "retry_eps": None},
}


@dataclasses.dataclass
class Record:
    """One QP problem met in a rollout and what the driver did for it."""

    problem: tuple  # (state, qdd_des, points_m, active, normals, external_wrench)
    osqp_called: bool
    stages: int


def record_rollouts(
    policy: Callable[[np.ndarray, np.random.Generator], np.ndarray],
    terrain: dict,
    n_steps: int,
    seed: int,
) -> tuple[list[list[Record]], object, ContactQpSettings]:
    """The QP problems of ``n_steps`` policy steps, one list per episode; body, settings."""
    env = gym.make("SRBTrack-Walk-v0", terrain=terrain, pushes=PUSHES)
    sim = env.unwrapped.sim
    qp = sim.qp
    plain_solve = qp.solve
    episodes: list[list[Record]] = [[]]

    def solve(state, qdd_des, points_m, active, normals, external_wrench=None):
        qp.last_stance_solve = None
        sol = plain_solve(state, qdd_des, points_m, active, normals, external_wrench)
        report = qp.last_stance_solve
        wrench = None if external_wrench is None else np.array(external_wrench, float)
        problem = (state.copy(), *(np.array(a) for a in (qdd_des, points_m, active, normals)))
        episodes[-1].append(
            Record(
                (*problem, wrench),
                report is not None,
                report.stages if report else 0,
            )
        )
        return sol

    qp.solve = solve
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for step in range(n_steps):
        obs, _, terminated, truncated, _ = env.step(policy(obs, rng))
        if (terminated or truncated) and step < n_steps - 1:
            obs, _ = env.reset(seed=seed + step + 1)
            episodes.append([])
    return episodes, env.unwrapped.body, env.unwrapped.qp_settings


def replay(episodes: list[list[Record]], body, settings: ContactQpSettings) -> tuple[list, float]:
    """The solutions of every recorded problem, each episode on a fresh (cold) ContactQp,
    and the CPU seconds it took (the solvers' set-ups included, alike for every variant)."""
    out = []
    start = time.process_time()
    for episode in episodes:
        qp = ContactQp(body, settings)
        out.extend(qp.solve(*rec.problem) for rec in episode)
    return out, time.process_time() - start


def wrench_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Max |component| of a wrench difference (N and N m)."""
    return float(np.abs(a - b).max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600, help="policy steps per scenario")
    parser.add_argument("--tol", type=float, default=1e-3, help="changed: wrench gap / m g")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=3, help="timed replays, best kept")
    args = parser.parse_args()

    policies: dict[str, Callable] = {
        "random actions": lambda obs, rng: rng.uniform(-1.0, 1.0, 10).astype(np.float32)
    }
    try:
        from trainers.policy import Policy

        walk = Policy.load("walk")
        policies["walk policy"] = lambda obs, rng: walk(obs, 10)
    except (ImportError, FileNotFoundError) as err:  # the policy needs the training extras
        print(f"(walk policy skipped: {err})")

    print(f"{args.steps} policy steps per scenario, pushes {PUSHES}; changed: wrench gap to")
    print(f"the default > {args.tol:g} m g. Stage counts are per OSQP-solved QP problem.")
    header = f"{'scenario':32s} {'QPs':>6s} {'OSQP':>6s} {'refine':>6s} {'retry':>6s}"
    for name in VARIANTS:
        header += f" | {name + ': chg':>16s} {'max/mg':>8s}"
    header += f" | {'BVLS err/mg on stage steps: default':>36s} " + " ".join(VARIANTS)
    print(header + " | CPU time / default's: " + " ".join(VARIANTS))
    totals = {"solves": 0, "refine": 0, "retry": 0}
    totals.update({name: 0 for name in VARIANTS})
    totals_s = dict.fromkeys(["default", *VARIANTS], 0.0)
    for policy_name, policy in policies.items():
        for terrain_name, terrain in TERRAINS.items():
            episodes, body, settings = record_rollouts(policy, terrain, args.steps, args.seed)
            records = [rec for episode in episodes for rec in episode]
            weight = body.mass_kg * STANDARD_GRAVITY
            solved = [rec for rec in records if rec.osqp_called]
            has_refine = settings.refine_eps is not None
            refine = sum(rec.stages >= 1 for rec in solved) if has_refine else 0
            retry = sum(rec.stages >= (2 if has_refine else 1) for rec in solved)
            runs = {"default": settings}
            runs.update({name: dataclasses.replace(settings, **c) for name, c in VARIANTS.items()})
            sols, best = {}, dict.fromkeys(runs, np.inf)
            for _ in range(args.repeats):  # alternating rounds: load hits every variant alike
                for name, variant in runs.items():
                    sols[name], seconds = replay(episodes, body, variant)
                    best[name] = min(best[name], seconds)
            default = sols["default"]
            row = f"{policy_name + ', ' + terrain_name:32s} {len(records):6d} {len(solved):6d}"
            row += f" {refine:6d} {retry:6d}"
            staged = [i for i, rec in enumerate(records) if rec.stages]
            refs = {
                i: bvls_reference(body, *records[i].problem[:5], settings, records[i].problem[5])[1]
                for i in staged
            }
            errors = {
                "default": max(
                    (wrench_gap(default[i].contact_wrench, refs[i]) for i in staged), default=0.0
                )
            }
            for name in VARIANTS:
                gaps = [
                    wrench_gap(s.contact_wrench, d.contact_wrench)
                    for s, d in zip(sols[name], default, strict=True)
                ]
                changed = sum(g > args.tol * weight for g in gaps)
                totals[name] += changed
                row += f" | {changed:16d} {max(gaps) / weight:8.1e}"
                errors[name] = max(
                    (wrench_gap(sols[name][i].contact_wrench, refs[i]) for i in staged),
                    default=0.0,
                )
            row += " | " + " ".join(f"{err / weight:8.1e}" for err in errors.values())
            row += " | " + " ".join(f"{best[name] / best['default']:5.2f}" for name in VARIANTS)
            print(row)
            for name in runs:
                totals_s[name] += best[name]
            totals["solves"] += len(solved)
            totals["refine"] += refine
            totals["retry"] += retry
    n = max(totals["solves"], 1)
    print(
        f"all: {totals['solves']} OSQP-solved problems; "
        f"refine {totals['refine'] / n:.1%}, retry {totals['retry'] / n:.1%}; changed beyond "
        + ", ".join(f"{name} {totals[name]} ({totals[name] / n:.1%})" for name in VARIANTS)
    )
    print(
        "replay CPU time per OSQP-solved problem: "
        + ", ".join(f"{name} {sec / n * 1e6:.1f} us" for name, sec in totals_s.items())
        + "; ratio to default: "
        + ", ".join(f"{name} {totals_s[name] / totals_s['default']:.3f}" for name in VARIANTS)
    )


if __name__ == "__main__":
    main()
