"""Plot of a reference SRB motion: COM height, COM speed and the contact timeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from srb_env.atomic import atomic_path
from srb_env.character.character import FOOT_SIDES
from srb_env.reference.srb_reference import ReferenceSRB
from srb_env.reference.summary import summarize


def plot_reference(ref: ReferenceSRB, path: str | Path) -> Path:
    """Write a PNG with three aligned panels over the clip's time axis; returns its path."""
    t = ref.times_s
    summary = summarize(ref)
    fig = Figure(figsize=(8, 6))
    axes = fig.subplots(3, 1, sharex=True, height_ratios=[2, 2, 1])
    axes[0].plot(t, ref.com_pos_m[:, 2], color="tab:blue")
    axes[0].set_ylabel("COM height (m)")
    axes[1].plot(t, np.linalg.norm(ref.com_vel_mps[:, :2], axis=1), color="tab:orange")
    axes[1].axhline(summary.mean_speed_mps, color="gray", ls="--", lw=0.8, label="mean")
    axes[1].set_ylabel("COM speed (m/s)")
    axes[1].legend(loc="upper right", fontsize=8)
    for f, intervals in enumerate(ref.intervals()):
        spans = [(a, b - a) for a, b in intervals]
        if ref.loop:  # a stance across the seam also shows at the start
            spans += [(a - ref.duration_s, b - a) for a, b in intervals if b > ref.duration_s]
        axes[2].broken_barh(spans, (f - 0.35, 0.7), color=("tab:green", "tab:red")[f])
    axes[2].set_yticks([0, 1], [f"{s} foot" for s in FOOT_SIDES])
    axes[2].set_ylim(-0.6, 1.6)
    axes[2].set_xlabel("time (s)")
    axes[2].set_xlim(t[0], t[-1])
    stance = ", ".join(f"{s} {v:.0%}" for s, v in summary.stance_fraction.items())
    fig.suptitle(
        f"{ref.name}: {summary.duration_s:.2f} s cycle, stance {stance}, "
        f"flight {summary.flight_time_s:.2f} s, {summary.mean_speed_mps:.2f} m/s"
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return Path(path)
