"""The reference's contact schedule in time: touch-downs, and its mean speed.

Facts about a reference motion that the simulation (the swing feet aim at the next
touch-down, eq. 1 and 4) and the task (eq. 5, the contact-timing rule) both read.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

from srb_env.reference.srb_reference import ReferenceSRB


def mean_speed_mps(ref: ReferenceSRB) -> float:
    """v_bar of eq. 5: the reference COM's mean horizontal speed (m/s) over the clip.

    A loop's is its cycle displacement over its period; an open clip's, its first-to-last
    horizontal COM displacement over its duration.
    """
    if ref.loop:
        shift = ref.cycle_offset_m[:2]
    else:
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
