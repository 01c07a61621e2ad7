"""Transitions between controllers without additional training: issue 12's targets.

For each pair (A, B) asked (default: walk_push -> run -> walk_push and walk_push -> jump_noise
-> walk_push, the shipped policies that share the body anchor), ``--episodes`` seeded
episodes of a plan A for 3-4 s, B for ``--b-seconds``, A for 4 s, each change blended
over ``--blend-s`` (``trainers.blended_policy``); the first segment's length is drawn
per seed and the episode starts at a random phase, so the transitions fall at random
phases. Reported per pair:

* survival: the share of episodes that stand to the end, and the falls per segment,
  each counted against the segment whose controller was in force or blending in when it
  fell (read off the rollout: a segment's transition waits for a gait event, up to a
  cycle of the controller before);
* full-body jerk (``mmik.quality.jerk_rms``, joint RMS in rad/s^3, on the episodes that
  survived, retargeted at 30 fps with each controller's shipped deltas): over the 1 s
  centred on each transition (which starts at a gait event after its segment's start:
  the times are read off the rollout), against the steady state of the policies on
  either side, each from 1 s after a transition ends to 0.25 s before the next starts,
  and the ratio of the transition's to the larger steady figure of the two sides.

    .venv/bin/python benchmarks/transitions.py [--episodes 20] [--blend-s 0.5]
        [--pairs walk_push:run walk_push:jump_noise] [--env-kwargs JSON] [--no-jerk]

Prints a markdown table (docs/steering.md).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

from mmik.deltas import load_deltas  # noqa: E402
from mmik.quality import jerk_rms  # noqa: E402
from mmik.retarget import retarget  # noqa: E402
from srb_env.locations import policies_dir  # noqa: E402
from srb_env.motion import load_motion  # noqa: E402
from trainers.rollout import PlanSegment, record_plan  # noqa: E402

#: Flat ground, no pushes, no commands; each controller on its own phase clock, as
#: trained (``"phase_params"`` given here would run every controller on it).
DEFAULT_ENV_KWARGS = {"pushes": None}
FPS = 30.0
WINDOW_S = 1.0
#: The steady part of a segment starts this long after its blend ends (s) and stops this
#: long before the next blend starts.
SETTLE_S, MARGIN_S = 1.0, 0.25


def episode_plan(a: str, b: str, seed: int, b_seconds: float, blend_s: float) -> list[PlanSegment]:
    """A -> B -> A with a first segment of 3-4 s drawn from ``seed``."""
    first = 3.0 + float(np.random.default_rng(1000 + seed).uniform(0.0, 1.0))
    return [
        PlanSegment(None, first, a),
        PlanSegment(None, b_seconds, b, blend_s),
        PlanSegment(None, 4.0, a, blend_s),
    ]


def transition_starts(controller: np.ndarray, time_s: np.ndarray) -> list[float]:
    """The times (s) at which each transition of a rollout's (N, 2) ``controller`` pairs
    began (the first step off the controller before alone), the last one perhaps
    unfinished: a fall counts against the segment whose controller was in force or
    blending in (a segment's transition waits for a gait event, up to a cycle of the
    controller before, so the plan's times do not say)."""
    return [
        float(time_s[k])
        for k in range(1, len(controller))
        if controller[k - 1, 0] == controller[k - 1, 1]
        and (controller[k] != controller[k - 1]).any()
    ]


def transition_spans(controller: np.ndarray, time_s: np.ndarray) -> list[tuple[float, float]]:
    """(start, end) times (s) of each finished transition in a rollout's (N, 2)
    ``controller`` pairs: from :func:`transition_starts` to the first step under the next
    controller alone (a switch: one step). Transitions start at a gait event after their
    segment's start (``BlendedController.start``), so they are read off the rollout."""
    ends = [
        float(time_s[k])
        for k in range(1, len(controller))
        if controller[k, 0] == controller[k, 1] and (controller[k] != controller[k - 1]).any()
    ]
    return list(zip(transition_starts(controller, time_s), ends, strict=False))


def windows(spans: list[tuple[float, float]], end_s: float) -> tuple[list, list]:
    """The 1 s windows centred on each transition, and the steady part between them (s)."""
    blends = [((a + b) / 2 - WINDOW_S / 2, (a + b) / 2 + WINDOW_S / 2) for a, b in spans]
    starts = [0.0] + [b + SETTLE_S for _, b in spans]
    stops = [a - MARGIN_S for a, _ in spans] + [end_s - MARGIN_S]
    return blends, list(zip(starts, stops, strict=True))


def full_body(recorder, controllers) -> tuple[np.ndarray, float, object]:
    """The episode retargeted at 30 fps with each controller's shipped deltas."""
    clips = []
    for c in controllers:
        motion = load_motion(c.settings["motion"])
        clips.append((motion, c.ref, load_deltas(policies_dir() / c.name / "deltas.npz")))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = retarget(recorder.rollout(), *clips[0], more_clips=tuple(clips[1:]))
    return result.q, result.dt_s, clips[0][0].character.model


def window_jerk(model, q: np.ndarray, dt_s: float, span: tuple[float, float]) -> float:
    first, last = max(0, round(span[0] / dt_s)), min(len(q), round(span[1] / dt_s) + 1)
    return jerk_rms(model, q[first:last], dt_s)[0]


def measure_pair(a: str, b: str, args: argparse.Namespace) -> dict:
    env_kwargs = {**DEFAULT_ENV_KWARGS, **json.loads(args.env_kwargs or "{}")}
    survived, ratios, at_blend, steady_a, steady_b, falls = 0, [], [], [], [], []
    for seed in range(args.seed, args.seed + args.episodes):
        recorder, fell, plan, controllers = record_plan(
            episode_plan(a, b, seed, args.b_seconds, args.blend_s), a, env_kwargs, seed
        )
        recorder.close()
        if fell is not None:
            rollout = recorder.rollout()
            begun = transition_starts(rollout.controller, rollout.time_s)
            k, end = len(begun), rollout.time_s[-1]
            since = end - [0.0, *begun][k]
            where = f"{since:.2f} s after segment {k}'s controller ({plan[k].controller}) came in"
            print(f"  {a}->{b} seed {seed}: fell ({fell}) at {end:.2f} s, {where}")
            falls.append(k)
            continue
        survived += 1
        if args.no_jerk:
            continue
        q, dt_s, model = full_body(recorder, controllers)
        rollout = recorder.rollout()
        spans = transition_spans(rollout.controller, rollout.time_s)
        if len(spans) != len(plan) - 1:
            print(f"  {a}->{b} seed {seed}: {len(spans)} transitions done, no jerk")
            continue
        blends, steady = windows(spans, float(rollout.time_s[-1]))
        side = [window_jerk(model, q, dt_s, span) for span in steady]
        for k, span in enumerate(blends):
            jerk = window_jerk(model, q, dt_s, span)
            at_blend.append(jerk)
            ratios.append(jerk / max(side[k], side[k + 1]))
        steady_a += [side[0], side[2]]
        steady_b.append(side[1])
    row = {
        "pair": f"{a} -> {b} -> {a}",
        "episodes": args.episodes,
        "survival": survived / args.episodes,
    }
    row["falls_per_segment"] = "/".join(str(falls.count(k)) for k in range(3))
    if ratios:
        row.update(
            transition_jerk=float(np.median(at_blend)),
            steady_a=float(np.median(steady_a)),
            steady_b=float(np.median(steady_b)),
            ratio_median=float(np.median(ratios)),
            ratio_max=float(np.max(ratios)),
        )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--blend-s", type=float, default=0.5)
    parser.add_argument("--b-seconds", type=float, default=4.0)
    parser.add_argument("--pairs", nargs="+", default=["walk_push:run", "walk_push:jump_noise"])
    parser.add_argument(
        "--env-kwargs", help="JSON, over the defaults " + json.dumps(DEFAULT_ENV_KWARGS)
    )
    parser.add_argument("--no-jerk", action="store_true", help="survival only (no MMIK)")
    args = parser.parse_args()
    rows = [measure_pair(*pair.split(":"), args) for pair in args.pairs]
    keys = list(max(rows, key=len))
    print(
        f"\nblend {args.blend_s} s, {args.episodes} episodes from seed {args.seed}; jerk in rad/s^3"
    )
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for row in rows:
        cells = [
            f"{row[k]:.3g}" if isinstance(row.get(k), float) else str(row.get(k, "")) for k in keys
        ]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
