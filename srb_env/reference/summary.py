"""Gait statistics of a reference SRB motion (what ``srb-ref`` prints)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from srb_env.character.character import FOOT_SIDES
from srb_env.reference.srb_reference import ReferenceSRB


@dataclass(frozen=True)
class GaitSummary:
    """Per-clip numbers, over one cycle (the whole clip if it does not loop).

    Attributes:
        duration_s: cycle length.
        stance_fraction: per foot, fraction of the cycle in contact.
        double_stance_fraction: fraction with both feet down.
        flight_time_s: time with no foot down.
        mean_speed_mps: mean horizontal COM speed.
        com_height_range_m: (min, max) COM height.
        touchdowns: per foot, the number of touch-downs.
    """

    duration_s: float
    stance_fraction: dict[str, float]
    double_stance_fraction: float
    flight_time_s: float
    mean_speed_mps: float
    com_height_range_m: tuple[float, float]
    touchdowns: dict[str, int]


def summarize(ref: ReferenceSRB) -> GaitSummary:
    """Compute the ``GaitSummary`` of ``ref`` (frame counts over the cycle's distinct frames)."""
    n = ref.frames_per_cycle
    contact = ref.contact[:n]
    speed = np.linalg.norm(ref.com_vel_mps[:n, :2], axis=1)
    return GaitSummary(
        duration_s=ref.duration_s,
        stance_fraction={s: float(contact[:, f].mean()) for f, s in enumerate(FOOT_SIDES)},
        double_stance_fraction=float(contact.all(axis=1).mean()),
        flight_time_s=float((~contact.any(axis=1)).sum() * ref.dt_s),
        mean_speed_mps=float(speed.mean()),
        com_height_range_m=(float(ref.com_pos_m[:, 2].min()), float(ref.com_pos_m[:, 2].max())),
        touchdowns={s: len(iv) for s, iv in zip(FOOT_SIDES, ref.intervals(), strict=True)},
    )


def turn_line(ref: ReferenceSRB) -> str:
    """How the clip turns and what playback keeps."""
    if not ref.loop:
        rate = ref.turn_deg / ref.duration_s if ref.duration_s > 0 else 0.0
        return f"turn {ref.turn_deg:+.1f} deg over the clip ({rate:+.1f} deg/s)"
    kept = np.degrees(ref.cycle_yaw_rad)
    played = f"played along its arc ({kept:+.1f} deg a cycle)" if kept else "played straight"
    return f"turn {ref.turn_deg:+.1f} deg per cycle, {played}"


def format_summary(ref: ReferenceSRB, summary: GaitSummary) -> str:
    """A few readable lines."""
    stance = ", ".join(f"{s} {v:.0%}" for s, v in summary.stance_fraction.items())
    lo, hi = summary.com_height_range_m
    ground = np.asarray(ref.ground_height_m) * 100
    params = ref.contact_params
    return "\n".join(
        [
            f"{ref.name}: {ref.num_frames} frames at {1 / ref.dt_s:.0f} fps, "
            f"{'loop' if ref.loop else 'open'}, {summary.duration_s:.3f} s per cycle, "
            f"mass {ref.mass_kg:.1f} kg",
            f"  stance {stance}; double stance {summary.double_stance_fraction:.0%}; "
            f"flight {summary.flight_time_s:.3f} s; touch-downs {summary.touchdowns}",
            f"  contacts below {params.height_threshold_m:.2f} m and "
            f"{params.speed_threshold_mps:.2f} m/s; ground in the source "
            f"{ground.min():+.1f} to {ground.max():+.1f} cm",
            f"  mean speed {summary.mean_speed_mps:.2f} m/s; COM height {lo:.3f}-{hi:.3f} m; "
            f"{turn_line(ref)}; orientation drift removed {ref.loop_drift_deg:.1f} deg",
        ]
    )
