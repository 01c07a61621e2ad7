"""Foot contact detection on a reference clip, from contact-point height and speed.

A contact point touches the ground in a frame when it is lower than
``height_threshold_m`` above the ground and slower than ``speed_threshold_mps``;
a foot is in contact when any of its points is. Runs of contact or of swing
shorter than ``min_duration_s`` are merged into their neighbours (mocap noise
makes one-frame blips). Looping clips are treated as circular.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ContactParams:
    """Thresholds of the contact detector (overridable per clip).

    Attributes:
        height_threshold_m: a point closer to the ground than this may be in contact.
        speed_threshold_mps: ... and must move slower than this.
        min_duration_s: contact and swing runs shorter than this are removed.
    """

    height_threshold_m: float = 0.05
    speed_threshold_mps: float = 0.5
    min_duration_s: float = 0.07

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"ContactParams.{name} = {value} must be a finite value >= 0")


def boolean_runs(flags: np.ndarray, circular: bool) -> list[tuple[int, int, bool]]:
    """Maximal runs (start, length, value) of a boolean sequence; circular runs may wrap."""
    n = len(flags)
    change = np.flatnonzero(flags != np.roll(flags, 1)) if circular else None
    if circular:
        if change.size == 0:
            return [(0, n, bool(flags[0]))]
        starts = change
        lengths = np.diff(np.r_[starts, starts[0] + n])
    else:
        starts = np.r_[0, np.flatnonzero(flags[1:] != flags[:-1]) + 1]
        lengths = np.diff(np.r_[starts, n])
    return [(int(s), int(k), bool(flags[s])) for s, k in zip(starts, lengths, strict=True)]


def remove_short_runs(flags: np.ndarray, min_frames: int, circular: bool) -> np.ndarray:
    """Flip runs shorter than ``min_frames`` (shortest first) until none is left.

    Args:
        flags: (T,) booleans.
        min_frames: minimum run length kept.
        circular: whether frame T-1 is followed by frame 0.
    """
    flags = np.asarray(flags, dtype=bool).copy()
    n = len(flags)
    while True:
        runs = boolean_runs(flags, circular)
        if len(runs) <= 1:
            return flags
        # Leading/trailing runs of an open clip are cut by the clip's ends: keep them.
        inner = runs if circular else runs[1:-1]
        short = [r for r in inner if r[1] < min_frames]
        if not short:
            return flags
        start, length, value = min(short, key=lambda r: r[1])
        flags[(start + np.arange(length)) % n] = not value


def detect_foot_contacts(
    point_height_m: np.ndarray,
    point_speed_mps: np.ndarray,
    dt_s: float,
    loop: bool,
    params: ContactParams,
) -> np.ndarray:
    """Per-frame contact flags of each foot.

    Args:
        point_height_m: (T, F, K) contact-point heights above the ground.
        point_speed_mps: (T, F, K) contact-point speeds.
        dt_s: frame time.
        loop: whether the clip is circular (its last frame repeats the first).
        params: thresholds.

    Returns:
        (T, F) booleans.
    """
    touching = (point_height_m < params.height_threshold_m) & (
        point_speed_mps < params.speed_threshold_mps
    )
    foot = touching.any(axis=2)
    min_frames = max(1, round(params.min_duration_s / dt_s))
    lowest = point_height_m.min(axis=2)
    if loop:
        # The last frame repeats the first: clean the cycle without it, then copy frame 0.
        cycle = np.stack([remove_short_runs(f, min_frames, True) for f in foot[:-1].T], axis=1)
        cycle = fill_short_flights(cycle, lowest[:-1], min_frames, True)
        return np.vstack([cycle, cycle[:1]])
    cleaned = np.stack([remove_short_runs(f, min_frames, False) for f in foot.T], axis=1)
    return fill_short_flights(cleaned, lowest, min_frames, False)


def fill_short_flights(
    contact: np.ndarray, lowest_m: np.ndarray, min_frames: int, circular: bool
) -> np.ndarray:
    """``contact`` (T, F) with every flight (no foot down) shorter than ``min_frames`` given
    to the foot lowest over it (``lowest_m`` (T, F)): each foot's runs are long enough,
    but one lifting just before the other lands leaves a blip of flight a walk has not."""
    out = contact.copy()
    n = len(out)
    runs = boolean_runs(out.any(axis=1), circular)
    inner = runs if circular else runs[1:-1]
    for start, length, touching in inner:
        if touching or length >= min_frames or length == n:
            continue
        frames = (start + np.arange(length)) % n
        out[frames, int(np.argmin(lowest_m[frames].min(axis=0)))] = True
    return out


def contact_intervals(contact: np.ndarray, times_s: np.ndarray, loop: bool) -> list[np.ndarray]:
    """Touch-down and touch-off times of each foot.

    Args:
        contact: (T, F) flags.
        times_s: (T,) frame times.
        loop: circular clip (last frame repeats the first). A stance that spans the
            seam is reported once, with its touch-off time beyond the cycle's end.

    Returns:
        per foot, an (N, 2) array of [touch-down, touch-off] times in seconds. For an
        open clip, a stance already under way at the start begins at times_s[0] and one
        still under way at the end stops at times_s[-1].
    """
    n = len(times_s) - 1 if loop else len(times_s)
    period = times_s[-1] - times_s[0] if loop else 0.0
    out = []
    for flags in contact[:n].T:
        intervals = []
        for start, length, value in boolean_runs(flags, loop):
            if not value:
                continue
            stop = start + length
            t_off = times_s[stop] if stop < n else times_s[stop - n] + period
            if not loop and stop == n:
                t_off = times_s[n - 1]
            intervals.append((times_s[start], t_off))
        out.append(np.asarray(intervals, dtype=float).reshape(-1, 2))
    return out
