"""The reference's contact schedule in time: touch-downs, and its mean speed.

Facts about a reference motion that the simulation (the swing feet aim at the next
touch-down, eq. 1 and 4) and the task (eq. 5, the contact-timing rule) both read.
"""

from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.reference.srb_reference import ReferenceSRB


def mean_speed_mps(ref: ReferenceSRB) -> float:
    """v_bar of eq. 5: the reference COM's mean horizontal speed (m/s) over the clip.

    A loop's is its cycle displacement over its period (for a loop turning theta a cycle,
    the circular arc through it: chord x (theta / 2) / sin(theta / 2)); an open clip's,
    its first-to-last horizontal COM displacement over its duration.
    """
    if ref.loop:
        half = 0.5 * abs(float(ref.cycle_yaw_rad))
        arc = half / math.sin(half) if half > 1e-9 else 1.0
        return arc * float(np.linalg.norm(ref.cycle_offset_m[:2])) / ref.duration_s
    shift = ref.com_pos_m[-1, :2] - ref.com_pos_m[0, :2]
    return float(np.linalg.norm(shift)) / ref.duration_s


def touchdown_times_s(ref: ReferenceSRB) -> list[list[float]]:
    """Per foot, the sorted touch-down times (s) within one clip, in [0, T)."""
    period = ref.duration_s
    out = []
    for intervals in ref.intervals():
        starts = intervals[:, 0] % period if ref.loop else intervals[:, 0]
        out.append(sorted(float(t) for t in starts))
    return out


def next_touchdown_s(
    touchdowns_s: list[float], time_s: float, period_s: float, loop: bool
) -> float:
    """The first reference time >= ``time_s`` at which a foot touches down.

    Args:
        touchdowns_s: the foot's sorted touch-down times within one clip, in [0, T).
        time_s: reference time tau (s), any real for a loop.
        period_s: clip period T (s).
        loop: whether the clip repeats (touch-downs recur every T).

    Returns:
        The time (s); ``inf`` when the foot never touches down again (open clip, or a foot
        without stance).
    """
    if not touchdowns_s:
        return math.inf
    if not loop:
        i = bisect.bisect_left(touchdowns_s, time_s)
        return touchdowns_s[i] if i < len(touchdowns_s) else math.inf
    cycle = math.floor(time_s / period_s)
    base = cycle * period_s
    i = bisect.bisect_left(touchdowns_s, time_s - base)
    # The next cycle's first touch-down as (cycle + 1) T + t_0: the same float whichever
    # cycle the question is asked from (ReferenceClock reuses answers).
    return (
        base + touchdowns_s[i]
        if i < len(touchdowns_s)
        else (cycle + 1) * period_s + touchdowns_s[0]
    )


class TouchdownTable(NamedTuple):
    """The touch-down schedule as compiled data (:func:`next_touchdowns`).

    Attributes:
        times_s: (F, K) per foot its sorted touch-down times within one clip
            (:func:`touchdown_times_s`) in the first ``counts[j]`` entries, padded with inf.
        counts: (F,) int64, the number of touch-downs per foot.
        period_s: clip period T (s).
        loop: whether the clip repeats.
    """

    times_s: np.ndarray
    counts: np.ndarray
    period_s: float
    loop: bool


def touchdown_table(ref: ReferenceSRB) -> TouchdownTable:
    """The reference's :class:`TouchdownTable`."""
    per_foot = touchdown_times_s(ref)
    times = np.full((len(per_foot), max(1, *(len(t) for t in per_foot))), np.inf)
    for j, foot in enumerate(per_foot):
        times[j, : len(foot)] = foot
    counts = np.array([len(t) for t in per_foot], dtype=np.int64)
    return TouchdownTable(times, counts, float(ref.duration_s), bool(ref.loop))


@njit(cache=True)
def next_touchdowns(time_s: float, table: TouchdownTable) -> np.ndarray:
    """(F,) :func:`next_touchdown_s` of every foot, compiled: the same floats (the same
    operations in the same order; tested)."""
    n_feet = table.counts.shape[0]
    out = np.empty(n_feet)
    period = table.period_s
    for j in range(n_feet):
        count = table.counts[j]
        times = table.times_s[j]
        if count == 0:
            out[j] = math.inf
            continue
        cycle = math.floor(time_s / period) if table.loop else 0
        base = cycle * period if table.loop else 0.0
        local = time_s - base if table.loop else time_s
        i = 0  # bisect_left: the first touch-down >= local
        while i < count and times[i] < local:
            i += 1
        if i < count:
            out[j] = base + times[i] if table.loop else times[i]
        elif table.loop:
            out[j] = (cycle + 1) * period + times[0]
        else:
            out[j] = math.inf
    return out
