"""Where a policy falls under a push: one push of ``--force-n`` for 0.2 s at the body, in
8 horizontal directions (0 deg: the clip's walking direction, +x; 90 deg: its left) and at
3 start times, on flat ground, each a 5 s episode from the same seeded start; and how
often the policy's action entries sit at the bounds of [-1, 1] (the action is clipped
there before its scale, docs/environment.md).

Prints per direction and start time whether the SRB fell (the time from the push to the
fall and the termination reason) and its lowest COM height, then the fraction of
saturated action entries over all the episodes and per entry. ``--trace DEG START_S``
prints one episode instead, every 0.05 s from the push on: the COM height and velocity
(heading frame), each foot's position relative to the COM (heading frame; stance
flagged) and the policy's landing offsets (docs/robustness.md, "Capture-point landing").
``--env-kwargs`` adds env keywords (e.g. ``'{"capture_gain": 1.0}'``).

Usage: PYTHONPATH=. python benchmarks/push_directions.py POLICY [--force-n 400]
    [--env-kwargs JSON] [--trace DEG START_S]
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import srb_env  # noqa: F401  (registers the ids)
from srb_env.spatial import heading_rad
from srb_env.task.action import ACTION_DIM
from trainers.policy import Policy

#: Push start times (s), spread over a gait cycle.
START_TIMES_S = (2.0, 2.25, 2.5)
#: Push directions (deg from +x, counter-clockwise).
DIRECTIONS_DEG = tuple(range(0, 360, 45))
#: Episode length (s).
EPISODE_S = 5.0


def push_episode(
    policy: Policy,
    force_n: float,
    direction_deg: float,
    start_s: float,
    env_kwargs: dict,
    trace: bool = False,
):
    """(fall or None, lowest COM height (m), (steps, ACTION_DIM) actions) of one episode;
    a fall is (seconds from the push start, termination reason). ``trace``: print the
    state every 0.05 s from the push on."""
    angle = np.radians(direction_deg)
    pushes = {
        "force_n": force_n,
        "duration_s": 0.2,
        "times_s": [start_s],
        "direction": [float(np.cos(angle)), float(np.sin(angle)), 0.0],
    }
    overrides = {"terrain": "flat", "randomize": None, "pushes": pushes, **env_kwargs}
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
        snap = sim.snapshot()
        lowest_m = min(lowest_m, float(snap.com_pos_m[2]))
        if trace and snap.time_s >= start_s and k % max(1, round(0.05 * hz)) == 0:
            print(_trace_line(snap, action))
        if terminated:
            return ((k + 1) / hz - start_s, info.get("termination_reason")), lowest_m, actions
    return None, lowest_m, actions


def _trace_line(snap, action: np.ndarray) -> str:
    """One line of ``--trace``: time, COM height and velocity, feet relative to the COM
    (heading frame; * marks stance) and the landing offsets (action entries 0-3)."""
    yaw = heading_rad(snap.rot)
    c, s = np.cos(yaw), np.sin(yaw)
    to_heading = np.array([[c, s], [-s, c]])
    v = to_heading @ snap.lin_vel_mps[:2]
    feet = (to_heading @ (snap.foot_pos_m[:, :2] - snap.com_pos_m[:2]).T).T
    feet_text = " ".join(
        f"{name}{'*' if stance else ' '}({x:+.2f},{y:+.2f})"
        for name, stance, (x, y) in zip("LR", snap.contact, feet, strict=True)
    )
    landing = " ".join(f"{a:+.1f}" for a in np.clip(action[:4], -1, 1))
    return (
        f"t={snap.time_s:5.2f} s  z={snap.com_pos_m[2]:.2f} m  "
        f"v=({v[0]:+.2f},{v[1]:+.2f}) m/s  feet {feet_text} m  landing [{landing}]"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy")
    parser.add_argument("--force-n", type=float, default=400.0)
    parser.add_argument("--env-kwargs", type=json.loads, default={})
    parser.add_argument("--trace", nargs=2, type=float, metavar=("DEG", "START_S"))
    args = parser.parse_args()
    policy = Policy.load(args.policy)
    if args.trace:
        direction, start = args.trace
        fall, _, _ = push_episode(policy, args.force_n, direction, start, args.env_kwargs, True)
        print("stands" if fall is None else f"falls {fall[0]:.2f} s after the push ({fall[1]})")
        return
    every_action = []
    falls = 0
    for direction in DIRECTIONS_DEG:
        for start in START_TIMES_S:
            fall, lowest_m, actions = push_episode(
                policy, args.force_n, direction, start, args.env_kwargs
            )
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
