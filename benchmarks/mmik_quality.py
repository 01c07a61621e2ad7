"""MMIK quality against the mocap floor: issue 11's targets for every shipped policy.

For each shipped policy (``assets/policies/*``): a rollout of ``--seconds`` (seed fixed)
on flat ground and on a 0.15 m height field (``srb-rollout``, pushes, the steered
policies' heading commands and walk_env's randomisation off: the floor is the clip as it
was captured), retargeted at 30 fps with the policy's own deltas, scored by
``mmik.quality`` (``mmik quality``); beside it, the floor: the policy's clip itself
scored the same way (``mmik quality --reference``), at the clip's pace and at the
rollout's (eq. 5 lets a policy play the clip faster; jerk scales with the pace cubed;
the verdicts are against the clip's own pace, the floors at the rollout's pace are shown
beside them). Then the deltas ablation term by term (flat: all deltas, Delta T off,
Delta v off, both off), and pushes of 200 N every 2 s at the head, an arm and a leg
(walk_push), scored by the share of pushes whose pushed point moves along the force
relative to the COM. Prints markdown tables (docs/mmik.md).

    .venv/bin/python benchmarks/mmik_quality.py [--seconds 15] [--seed 2] [--out DIR]

Rollouts are written to ``--out`` (default: a temporary directory) and reused when there.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

from mmik.cli import deltas_without  # noqa: E402
from mmik.deltas import load_deltas  # noqa: E402
from mmik.identity import load_rollout_motion  # noqa: E402
from mmik.quality import clip_quality, quality_report  # noqa: E402
from mmik.retarget import retarget  # noqa: E402
from srb_env.rollout_file import load_rollout  # noqa: E402
from trainers.cli import rollout_main  # noqa: E402

POLICY_DIR = Path(__file__).resolve().parents[1] / "assets" / "policies"
POLICIES = ("walk", "walk_push", "run", "jump")
TERRAINS = {"flat": None, "heightfield 0.15 m": {"kind": "heightfield", "amplitude_m": 0.15}}
#: Push points in the SRB frame (m): head, right arm, left leg.
PUSH_POINTS = {"head": (0.0, 0.0, 0.45), "arm": (0.0, -0.2, 0.25), "leg": (0.0, 0.1, -0.45)}
FPS = 30.0
#: Issue 11's targets: ratios to the floor (flat; the height field gets 1.25x each).
JERK_RATIO, SLIDING_RATIO, VELOCITY_RATIO, PENETRATION_CM = 1.5, 1.5, 2.0, 1.0


def rollout(out: Path, policy: str, seconds: float, seed: int, env_kwargs: dict) -> Path:
    if not out.is_file():
        args = [policy, "--seconds", str(seconds), "--seed", str(seed), "-o", str(out)]
        if rollout_main([*args, "--env-kwargs", json.dumps(env_kwargs)]) != 0:
            raise RuntimeError(f"srb-rollout {policy} failed")
    return out


def score(path: Path, policy: str, off: set[str]) -> tuple[dict, object, object]:
    roll = load_rollout(path)
    motion, ref = load_rollout_motion(roll, str(path))
    deltas = deltas_without(load_deltas(POLICY_DIR / policy / "deltas.npz"), off)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unconverged frames are counted in the report
        result = retarget(roll, motion, ref, deltas)
    return quality_report(result, motion.character), motion, ref


def verdict(value: float, floor: float, ratio: float) -> str:
    ok = "ok" if value <= ratio * floor else "NO"
    return f"{value:.3g} / {floor:.3g} ({value / floor:.2f}x {ok})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="rollout directory")
    parser.add_argument("--policies", nargs="+", default=list(POLICIES))
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="mmik_quality_"))
    out.mkdir(parents=True, exist_ok=True)
    seconds, dt = args.seconds, 1 / FPS
    print(f"rollouts in {out}; {seconds:g} s, seed {args.seed}, {FPS:g} fps\n")
    print(
        "| policy | ground | joint jerk (rad/s^3) MMIK / floor | stance sliding mean (cm/s) "
        "| sliding median (cm/s) | penetration max (cm) | hyperextended frames | unconverged "
        "frames | centroidal vel. err vs target (m/s) / floor | pace | jerk floor at pace "
        "| vel. floor at pace |"
    )
    print("| --- " * 12 + "|")
    floors: dict[tuple[str, float], dict] = {}
    for policy in args.policies:
        for ground, terrain in TERRAINS.items():
            # pushes, heading commands and training draws (walk_env) off: the floor is the
            # clip, straight and unpushed
            kwargs = {"pushes": None, "heading_commands": None, "randomize": None}
            kwargs.update({"terrain": terrain} if terrain else {})
            name = out / f"{policy}_{'flat' if terrain is None else 'hf'}.npz"
            path = rollout(name, policy, seconds, args.seed, kwargs)
            rep, motion, ref = score(path, policy, set())
            k = 1.0 if terrain is None else 1.25
            floor = floors.setdefault((motion.name, 1.0), clip_quality(motion, ref, seconds, dt))
            pace = round(rep["reference_rate"], 2)
            if (motion.name, pace) not in floors:
                floors[motion.name, pace] = clip_quality(motion, ref, seconds, dt, pace)
            pen = rep["penetration_max_cm"]
            cells = [
                verdict(rep[key], floor[key], ratio * k)
                for key, ratio in (
                    ("joint_jerk_rms_radps3", JERK_RATIO),
                    ("stance_sliding_mean_cmps", SLIDING_RATIO),
                    ("stance_sliding_median_cmps", SLIDING_RATIO),
                )
            ]
            cells.append(
                f"{pen:.2f} (floor {floor['penetration_max_cm']:.2f}) "
                + ("ok" if pen <= PENETRATION_CM * k else "NO")
            )
            cells += [str(rep["hyperextended_frames"]), str(rep["unconverged_frames"])]
            cells.append(
                verdict(
                    rep["centroidal_vel_error_vs_target_mean_mps"],
                    floor["centroidal_vel_error_vs_srb_mean_mps"],
                    VELOCITY_RATIO * k,
                )
            )
            at_pace = floors[motion.name, pace]
            cells += [f"{pace:.2f}x", f"{at_pace['joint_jerk_rms_radps3']:.4g}"]
            cells.append(f"{at_pace['centroidal_vel_error_vs_srb_mean_mps']:.3g}")
            print(f"| {policy} | {ground} | " + " | ".join(cells) + " |")
    print(
        "\nDeltas ablation (flat): centroidal velocity error against the SRB and against "
        "MMIK's target (m/s), average angular velocity error against the target (rad/s), "
        "joint jerk (rad/s^3), stance sliding mean (cm/s), contact target error mean (cm)\n"
    )
    print(
        "| policy | deltas | vel err vs SRB | vs target | ang. vel err vs target | joint jerk "
        "| sliding | contact err |"
    )
    print("| --- " * 8 + "|")
    ablations = (
        ("all", set()),
        ("Delta T off", {"com"}),
        ("Delta v off", {"velocity"}),
        ("both off", {"com", "velocity"}),
    )
    for policy in args.policies:
        for label, off in ablations:
            rep, _, _ = score(out / f"{policy}_flat.npz", policy, off)
            print(
                f"| {policy} | {label} | {rep['centroidal_vel_error_vs_srb_mean_mps']:.3f} "
                f"| {rep['centroidal_vel_error_vs_target_mean_mps']:.3f} "
                f"| {rep['angular_vel_error_vs_target_mean_radps']:.2f} "
                f"| {rep['joint_jerk_rms_radps3']:.4g} | {rep['stance_sliding_mean_cmps']:.3g} "
                f"| {rep['contact_target_error_mean_cm']:.2f} |"
            )
    print(
        "\nPushes of 200 N for 0.2 s every 2 s (walk_push): the pushed point along the push, "
        "relative to the COM\n"
    )
    print("| point (SRB frame, m) | pushes | along the force | share |")
    print("| --- | --- | --- | --- |")
    for where, point in PUSH_POINTS.items():
        pushes = {"force_n": 200.0, "duration_s": 0.2, "interval_s": 2.0}
        pushes["point_body_m"] = list(point)
        name = out / f"walk_push_push_{where}.npz"
        rep, _, _ = score(
            rollout(name, "walk_push", seconds, args.seed, {"pushes": pushes}), "walk_push", set()
        )
        share = rep["pushes_along_force"] / max(rep["pushes"], 1)
        print(f"| {where} {point} | {rep['pushes']} | {rep['pushes_along_force']} | {share:.2f} |")


if __name__ == "__main__":
    main()
