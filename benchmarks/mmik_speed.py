"""MMIK speed: seconds of compute per 1 s of full-body motion at 30 fps, one core.

Against the paper's Table 1 (MMIK with deltas 0.18-0.23 s per second of motion);
target <= 0.02 s. Input: a rollout that follows the reference (``reference_rollout``,
60 Hz, resampled to 30 fps) with deltas from a 4-cycle reference baseline, or with
``--rollout FILE --deltas FILE`` a saved policy rollout and its deltas. Timed: the whole
``retarget`` call (targets, then eq. 9 frame by frame), best of ``--repeats``, in CPU
time of this process (``time.process_time``: on a machine shared with other jobs, wall
time counts their share too); the delta computation is reported separately (it runs
once per policy). The baseline, measured in the same run: a fixed pinocchio workload
(``CALIBRATION_CALLS`` x ``computeJointJacobians`` + ``crba`` on the same character), so
the ratio stays comparable across machines and loads where seconds do not.

    .venv/bin/python benchmarks/mmik_speed.py [--seconds 10] [--repeats 3] [--profile]
    .venv/bin/python benchmarks/mmik_speed.py --rollout r.npz --deltas DELTAS.npz
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, before numpy loads its BLAS

import argparse  # noqa: E402
import cProfile  # noqa: E402
import pstats  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

from mmik.cli import stand_in_deltas  # noqa: E402
from mmik.deltas import load_deltas  # noqa: E402
from mmik.identity import load_rollout_motion  # noqa: E402
from mmik.reference_rollout import reference_rollout  # noqa: E402
from mmik.retarget import retarget  # noqa: E402
from srb_env.motion import load_motion  # noqa: E402
from srb_env.reference import load_reference  # noqa: E402
from srb_env.rollout_file import load_rollout  # noqa: E402

PAPER_S_PER_S = (0.18, 0.23)
CALIBRATION_CALLS = 2000
TARGET_S_PER_S = 0.02
FPS = 30.0


def calibration_s(model: pin.Model, q: np.ndarray, repeats: int) -> float:
    """CPU seconds of the baseline workload (module docstring), best of ``repeats``."""
    data = model.createData()
    best = np.inf
    for _ in range(repeats):
        start = time.process_time()
        for _ in range(CALIBRATION_CALLS):
            pin.computeJointJacobians(model, data, q)
            pin.crba(model, data, q)
        best = min(best, time.process_time() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--clips", nargs="+", default=["walk", "run"])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--profile", action="store_true", help="cProfile one retarget call")
    parser.add_argument("--rollout", help="a saved rollout instead of reference rollouts")
    parser.add_argument("--deltas", help="its deltas (with --rollout)")
    args = parser.parse_args()
    print(f"MMIK at {FPS:g} fps, best of {args.repeats}, CPU time")
    for name in [args.rollout] if args.rollout else args.clips:
        start = time.process_time()
        if args.rollout:
            rollout = load_rollout(args.rollout)
            motion, ref = load_rollout_motion(rollout, args.rollout)
            deltas = load_deltas(args.deltas)
        else:
            motion = load_motion(name)
            ref = load_reference(motion)
            deltas = stand_in_deltas(motion, ref, 32, FPS)
            rollout = reference_rollout(motion, ref, args.seconds, 1 / 60)
        delta_s = time.process_time() - start
        best = np.inf
        for _ in range(args.repeats):
            start = time.process_time()
            result = retarget(rollout, motion, ref, deltas)
            best = min(best, time.process_time() - start)
        duration = result.time_s[-1] - result.time_s[0]
        base = calibration_s(motion.character.model, result.q[0], args.repeats)
        unconverged = int((~getattr(result, "converged", np.ones(1, bool))).sum())
        per_frame_ms = 1e3 * best / len(result.q)
        iters = result.iterations
        print(
            f"{Path(name).stem:5s} {best / duration:.4f} s per 1 s of motion "
            f"({per_frame_ms:.2f} ms/frame, {iters.mean():.2f} iterations/frame, "
            f"{1e3 * best / iters.sum():.3f} ms/iteration, {unconverged} frames unconverged); "
            f"{best / duration / base:.2f} baselines per 1 s of motion (baseline {base:.3f} s); "
            f"loading / deltas {delta_s:.2f} s once; "
            f"paper {PAPER_S_PER_S[0]}-{PAPER_S_PER_S[1]} s, target <= {TARGET_S_PER_S} s"
        )
        if args.profile:
            profiler = cProfile.Profile()
            profiler.enable()
            retarget(rollout, motion, ref, deltas)
            profiler.disable()
            pstats.Stats(profiler).sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
