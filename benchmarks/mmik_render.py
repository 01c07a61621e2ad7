"""Full-body render speed: frames per second at 640 x 480 on one core, shaded vs stick figure.

The shaded MuJoCo renderer (``mmik.shaded``, headless GL from ``MUJOCO_GL``: egl or
osmesa) against the matplotlib stick figure (``mmik.render.StickFigureRenderer``, the
baseline, measured in the same run) on the same retargeted motion: a reference rollout
of the walk over a 0.15 m height field, 30 fps. Timed: ``draw(t)`` for consecutive
frames, best of ``--repeats`` passes (scene building excluded). Target: >= 10 frames/s.

    MUJOCO_GL=egl .venv/bin/python benchmarks/mmik_render.py [--frames 60] [--repeats 3]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import time  # noqa: E402

from mmik.cli import stand_in_deltas  # noqa: E402
from mmik.ground import ground_height_fn  # noqa: E402
from mmik.reference_rollout import reference_rollout  # noqa: E402
from mmik.render import StickFigureRenderer, box_half_extents  # noqa: E402
from mmik.retarget import retarget  # noqa: E402
from srb_env.motion import load_motion  # noqa: E402
from srb_env.reference import load_reference  # noqa: E402

TERRAIN = {"kind": "heightfield", "amplitude_m": 0.15}
TARGET_FPS = 10.0


def frames_per_second(renderer, frames: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for t in range(frames):
            renderer.draw(t)
        best = min(best, time.perf_counter() - start)
    return frames / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    motion = load_motion("walk")
    ref = load_reference(motion)
    roll = reference_rollout(motion, ref, args.frames / 30 + 0.1, 1 / 30)
    roll = dataclasses.replace(roll, meta={**roll.meta, "env": {"terrain": TERRAIN}})
    result = retarget(roll, motion, ref, stand_in_deltas(motion, ref, 32, 30.0))
    half = box_half_extents(ref.mass_kg, ref.mean_inertia_body_kgm2)
    ground = ground_height_fn(TERRAIN)
    stick = StickFigureRenderer(motion.character, result, half, ground, size_px=640)
    base = frames_per_second(stick, args.frames, args.repeats)
    print(f"stick figure (matplotlib, 640 x 640): {base:.1f} frames/s")
    from mmik.shaded import ShadedRenderer

    for reference in (False, True):
        shaded = ShadedRenderer(motion.character, result, half, ground, reference=reference)
        fps = frames_per_second(shaded, args.frames, args.repeats)
        label = "shaded + reference ghost" if reference else "shaded"
        print(
            f"{label} (MuJoCo {os.environ['MUJOCO_GL']}, 640 x 480): {fps:.1f} frames/s, "
            f"{fps / base:.1f}x the stick figure; target >= {TARGET_FPS:g}"
        )
        shaded.close()


if __name__ == "__main__":
    main()
