"""Phase rate and stride of policies on flat ground without commands, against their clip.

Issue 12's clock target: the phase rate within 10% of the clip's (1.0) and the stride
within 10% of the clip's. For each policy and seed, one rollout of ``--seconds`` on flat
ground without heading commands or pushes:

* phase rate = reference time played / simulated time (the clip plays at 1.0);
* stride = the SRB's horizontal COM displacement per clip cycle played, taken as the sum
  of the chords between the instants the reference time crosses a whole cycle (so the
  within-cycle sway and a slow drift of the heading do not count), divided by the clip's
  own horizontal displacement per cycle.

    PYTHONPATH=. python benchmarks/gait_rate.py walk walk_steer run_steer --seeds 3 --seconds 15

Prints one row a policy and seed, and the range per policy.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from trainers.policy import Policy
from trainers.rollout import record_rollout

FLAT_NO_COMMANDS = {"terrain": "flat", "heading_commands": None, "pushes": None}


def rate_and_stride(
    time_s: np.ndarray,
    reference_time_s: np.ndarray,
    com_pos_m: np.ndarray,
    cycle_s: float,
    cycle_offset_m: np.ndarray,
) -> tuple[float, float]:
    """(phase rate, stride / clip stride) of one rollout.

    Args:
        time_s, reference_time_s: (N,) simulated and reference time (s).
        com_pos_m: (N, 3) SRB COM.
        cycle_s: the clip's cycle duration (s).
        cycle_offset_m: (3,) the clip's displacement per cycle (m).
    """
    rate = (reference_time_s[-1] - reference_time_s[0]) / (time_s[-1] - time_s[0])
    cycle = np.floor(reference_time_s / cycle_s)
    marks = np.flatnonzero(np.diff(cycle) > 0) + 1
    if len(marks) < 2:
        raise ValueError("gait_rate: fewer than one whole clip cycle played; use more --seconds")
    chords = np.linalg.norm(np.diff(com_pos_m[marks, :2], axis=0), axis=1)
    clip_stride_m = float(np.linalg.norm(cycle_offset_m[:2]))
    return float(rate), float(chords.mean() / clip_stride_m)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("policies", nargs="+", help="shipped names, run dirs or policy files")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=20001, help="first seed")
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--env-kwargs", default="{}", help="JSON keywords on top (qp_solver)")
    args = parser.parse_args()
    extra = json.loads(args.env_kwargs)
    print("| policy | seed | survived s | phase rate (clip = 1) | stride / clip's |")
    print("| --- | --- | --- | --- | --- |")
    for name in args.policies:
        policy = Policy.load(name)
        env_id, kwargs = policy.env_for(None, {**FLAT_NO_COMMANDS, **extra})
        rates, strides = [], []
        for seed in range(args.seed, args.seed + args.seeds):
            recorder, _ = record_rollout(policy, env_id, kwargs, args.seconds, seed)
            ref = recorder.unwrapped.ref
            r = recorder.rollout()
            rate, stride = rate_and_stride(
                r.time_s, r.reference_time_s, r.com_pos_m, ref.duration_s, ref.cycle_offset_m
            )
            rates.append(rate)
            strides.append(stride)
            print(f"| {name} | {seed} | {r.time_s[-1]:.1f} | {rate:.3f} | {stride:.3f} |")
        print(
            f"| **{name}** | all | | {min(rates):.2f}-{max(rates):.2f} "
            f"| {min(strides):.2f}-{max(strides):.2f} |"
        )


if __name__ == "__main__":
    main()
