"""Pushing a box without retraining: survival, box travel and speed against mass and
friction (docs/objects.md).

Each case runs seeded episodes of a shipped policy (no pushes, no heading commands, no
randomisation) with one box placed ahead on its path, and reports survival, the fraction
of time the hands push, the box's travel and mean speed against the character's (over
the episode, and from the hands' first touch, when the box can first move), the mean
force on the box and the worst chest penetration::

    PYTHONPATH=. .venv/bin/python benchmarks/box_push.py --policy walk --episodes 20 \
        --masses 5,10,20,40 --frictions 0.3,0.5,0.8 --json out/box_push.json

Masses vary at the first friction; frictions at 20 kg.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import srb_env  # noqa: F401  (registers the envs)
from srb_env.atomic import atomic_path
from trainers.policy import Policy


def run_case(policy: Policy, box: dict, episodes: int, episode_s: float) -> dict:
    """One case's figures over ``episodes`` seeded episodes (seeds 0 .. episodes-1)."""
    env_id, kwargs = policy.env_for(
        None,
        {
            "obstacles": [box],
            "pushes": None,
            "heading_commands": None,
            "randomize": None,
            "episode_s": episode_s,
        },
    )
    env = gym.make(env_id, **kwargs)
    survived, touching, force, penetration = 0, [], [], 0.0
    box_speed, body_speed, box_pushed, body_pushed = [], [], [], []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        start = contact = env.unwrapped.snapshot()
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, _ = env.step(policy(obs, env.action_space.shape[0]))
            snap = env.unwrapped.snapshot()
            touching.append(bool(snap.hands_on_box[0]))
            if contact is start and snap.hands_on_box[0]:
                contact = snap  # the hands' first touch
            force.append(float(np.linalg.norm(snap.box_force_n[0])))
            penetration = max(penetration, float(snap.box_penetration_m[0]))
        survived += not terminated
        for since, box_out, body_out in (
            (start, box_speed, body_speed),
            (contact, box_pushed, body_pushed),
        ):
            seconds = max(snap.time_s - since.time_s, 1e-9)
            box_travel = snap.box_center_m[0, :2] - since.box_center_m[0, :2]
            box_out.append(np.linalg.norm(box_travel) / seconds)
            body_out.append(np.linalg.norm(snap.com_pos_m[:2] - since.com_pos_m[:2]) / seconds)
    env.close()
    return {
        "box": box,
        "survival": survived / episodes,
        "hands_on_box": float(np.mean(touching)),
        "box_speed_mps": float(np.mean(box_speed)),
        "body_speed_mps": float(np.mean(body_speed)),
        "box_over_body_speed": float(np.mean(box_speed) / np.mean(body_speed)),
        "box_over_body_speed_pushed": float(np.mean(box_pushed) / np.mean(body_pushed)),
        "mean_force_n": float(np.mean(force)),
        "max_penetration_m": penetration,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", default="walk")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--episode-s", type=float, default=10.0)
    parser.add_argument("--masses", default="5,10,20,40", help="kg, at the first friction")
    parser.add_argument("--frictions", default="0.5,0.3,0.8", help="at 20 kg")
    parser.add_argument("--box", default="{}", help="more box keywords, JSON")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args(argv)
    policy = Policy.load(args.policy)
    extra = json.loads(args.box)
    frictions = [float(f) for f in args.frictions.split(",")]
    cases = [{"mass_kg": float(m), "friction_mu": frictions[0]} for m in args.masses.split(",")]
    cases += [{"mass_kg": 20.0, "friction_mu": f} for f in frictions[1:]]
    rows = []
    for case in tqdm(cases, unit="case", file=sys.stderr):
        box = {"kind": "box", **case, **extra}
        rows.append(run_case(policy, box, args.episodes, args.episode_s))
    print(f"policy {args.policy}, {args.episodes} episodes of {args.episode_s} s a case")
    columns = (
        "mass (kg)",
        "friction",
        "survival",
        "hands on box",
        "box speed (m/s)",
        "body speed (m/s)",
        "box / body",
        "box / body from the first touch",
        "mean force (N)",
        "max penetration (cm)",
    )
    print("| " + " | ".join(columns) + " |")
    print("|" + " --- |" * len(columns))
    for row in rows:
        box = row["box"]
        print(
            f"| {box['mass_kg']:g} | {box['friction_mu']:g} | {row['survival']:.2f} | "
            f"{row['hands_on_box']:.2f} | {row['box_speed_mps']:.2f} | "
            f"{row['body_speed_mps']:.2f} | "
            f"{row['box_over_body_speed']:.2f} | {row['box_over_body_speed_pushed']:.2f} | "
            f"{row['mean_force_n']:.0f} | "
            f"{100 * row['max_penetration_m']:.2f} |"
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps({"policy": args.policy, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
