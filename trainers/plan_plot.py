"""Commanded against actual heading and speed of a rollout that followed a plan.

    python -m trainers.plan_plot ROLLOUT.npz PLAN.toml -o plot.png

Heading: the plan's segment headings (relative to the SRB's heading at the first step)
against the SRB's heading, unwrapped; a segment without a heading commands none and is
left blank. Speed: the clip speed of the controllers in force (each clip's mean
horizontal speed, blended with the rollout's weight) against the SRB's horizontal speed
(averaged over 0.25 s); blends are shaded.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from srb_env.atomic import atomic_path
from srb_env.reference.clip import load_clip
from srb_env.reference.schedule import mean_speed_mps
from srb_env.rollout_file import Rollout, load_rollout
from srb_env.spatial import yaw_of
from trainers.rollout import PlanSegment, load_plan

#: Window of the actual speed's moving average (s): a stride's bounce averaged out.
SPEED_WINDOW_S = 0.25


def commanded_heading_deg(rollout: Rollout, plan: list[PlanSegment]) -> np.ndarray:
    """(N,) the plan's heading at each step in degrees about world z (NaN: none)."""
    start = np.degrees(yaw_of(rollout.rot[0]))
    ends = np.cumsum([s.duration_s for s in plan])
    index = np.minimum(np.searchsorted(ends, rollout.time_s - 1e-9, side="right"), len(plan) - 1)
    heading = np.array([np.nan if s.heading_deg is None else s.heading_deg for s in plan])
    return start + heading[index]


def clip_speed_mps(rollout: Rollout) -> np.ndarray:
    """(N,) the blended mean speed of the clips of the controllers in force (m/s)."""
    speeds = np.array(
        [
            mean_speed_mps(load_clip(c["motion"]["source"], c["motion"].get("clip")).ref)
            for c in rollout.meta["controllers"]
        ]
    )
    a, b = speeds[rollout.controller[:, 0]], speeds[rollout.controller[:, 1]]
    return (1 - rollout.blend_weight) * a + rollout.blend_weight * b


def plot_plan(rollout: Rollout, plan: list[PlanSegment], path: Path) -> Path:
    """Write the two panels (module docstring) to ``path`` (PNG, atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rollout.time_s
    actual = np.degrees(np.unwrap(yaw_of(rollout.rot)))
    speed = np.linalg.norm(rollout.lin_vel_mps[:, :2], axis=1)
    width = max(1, round(SPEED_WINDOW_S / rollout.meta["dt_s"]))
    smooth = np.convolve(speed, np.ones(width) / width, mode="same")
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    top.plot(t, commanded_heading_deg(rollout, plan), "k--", label="commanded")
    top.plot(t, actual, label="SRB")
    top.set_ylabel("heading (deg)")
    bottom.plot(t, clip_speed_mps(rollout), "k--", label="controllers' clip speed")
    bottom.plot(t, smooth, label=f"SRB ({SPEED_WINDOW_S:g} s average)")
    bottom.set_ylabel("speed (m/s)")
    bottom.set_xlabel("time (s)")
    blending = rollout.blend_weight > 0
    for axis in (top, bottom):
        axis.fill_between(
            t, 0, 1, where=blending, color="0.85", transform=axis.get_xaxis_transform()
        )
        axis.legend(loc="best", fontsize=8)
        axis.grid(alpha=0.3)
    order = [s.controller for s in plan if s.controller]
    names = " -> ".join(n for i, n in enumerate(order) if i == 0 or n != order[i - 1])
    names = names or str(rollout.meta["policy"])
    top.set_title(f"{names}: commanded vs actual (blends shaded)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("rollout", type=Path)
    parser.add_argument("plan", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True, help="PNG file")
    args = parser.parse_args(argv)
    print(f"plot: {plot_plan(load_rollout(args.rollout), load_plan(args.plan), args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
