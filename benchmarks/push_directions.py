"""Where a policy falls under a push: one push of ``--force-n`` for 0.2 s at the body, in
8 horizontal directions (0 deg: the clip's walking direction, +x; 90 deg: its left) and at
3 start times, on flat ground, each a 5 s episode from the same seeded start; and how
often the policy's action entries sit at the bounds of [-1, 1] (the action is clipped
there before its scale, docs/environment.md).

Prints per direction and start time whether the SRB fell (the time from the push to the
fall and the termination reason) and its lowest COM height, then the fraction of
saturated action entries over all the episodes and per entry.

Usage: PYTHONPATH=. python benchmarks/push_directions.py POLICY [--force-n 400]
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import srb_env  # noqa: F401  (registers the ids)
from srb_env.task.action import ACTION_DIM
from trainers.policy import Policy

#: Push start times (s), spread over a gait cycle.
START_TIMES_S = (2.0, 2.25, 2.5)
#: Push directions (deg from +x, counter-clockwise).
DIRECTIONS_DEG = tuple(range(0, 360, 45))
#: Episode length (s).
EPISODE_S = 5.0


def push_episode(policy: Policy, force_n: float, direction_deg: float, start_s: float):
    """(fall or None, lowest COM height (m), (steps, ACTION_DIM) actions) of one episode;
    a fall is (seconds from the push start, termination reason)."""
    angle = np.radians(direction_deg)
    pushes = {
        "force_n": force_n,
        "duration_s": 0.2,
        "times_s": [start_s],
        "direction": [float(np.cos(angle)), float(np.sin(angle)), 0.0],
    }
    overrides = {"terrain": "flat", "randomize": None, "pushes": pushes}
    env_id, kwargs = policy.env_for(None, overrides)
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=0)
    sim = env.unwrapped.simulation
    hz = env.unwrapped.policy_hz
    actions, lowest_m = [], np.inf
    for k in range(int(EPISODE_S * hz)):
        action = np.asarray(policy(obs, ACTION_DIM))
        actions.append(action)
        obs, _, terminated, _, info = env.step(action)
        lowest_m = min(lowest_m, float(sim.snapshot().com_pos_m[2]))
        if terminated:
            return ((k + 1) / hz - start_s, info.get("termination_reason")), lowest_m, actions
    return None, lowest_m, actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy")
    parser.add_argument("--force-n", type=float, default=400.0)
    args = parser.parse_args()
    policy = Policy.load(args.policy)
    every_action = []
    falls = 0
    for direction in DIRECTIONS_DEG:
        for start in START_TIMES_S:
            fall, lowest_m, actions = push_episode(policy, args.force_n, direction, start)
            every_action += actions
            falls += fall is not None
            what = "stands" if fall is None else f"falls {fall[0]:.2f} s after ({fall[1]})"
            print(f"{direction:3d} deg, push at {start:.2f} s: {what}, lowest COM {lowest_m:.2f} m")
    saturated = np.abs(np.array(every_action)) >= 1.0
    print(f"{falls} falls in {len(DIRECTIONS_DEG) * len(START_TIMES_S)} episodes")
    print(f"saturated action entries {saturated.mean():.2f}; per entry", end=" ")
    print(np.round(saturated.mean(axis=0), 2).tolist())


if __name__ == "__main__":
    main()
