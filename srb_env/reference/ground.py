"""A clip's ground, per foot and over time, and the plausibility of its contacts.

Mocap floors are neither at z = 0 nor level: CMU takes have feet 3-9 cm above the
lowest point of the take, and in one the floor rises about 8 cm over 2.6 s. The ground
under the body at frame t is the 10th percentile of the lowest contact point's height
over a window of ``GROUND_WINDOW_S`` centred on t (the whole cycle of a shorter loop, so
a level clip keeps one ground); each foot's ground is the same percentile of its own
lowest point, kept within ``FOOT_GROUND_SPREAD_M`` above the body's (a foot that never
touches does not become its own ground).

A contact schedule is implausible where (:func:`contact_issues`):

* no foot is down but the COM is not falling: a true flight is ballistic, its mean
  vertical acceleration near -g; we flag a flight whose mean is above -g / 2;
* a foot stays in the air longer than ``MAX_SWING_S`` (no stance in a whole stride), or
  through a loop's whole cycle.
"""

from __future__ import annotations

import numpy as np

from srb_env.reference.contacts import boolean_runs

#: Ground window (s) and percentile.
GROUND_WINDOW_S = 2.0
GROUND_PERCENTILE = 10.0
#: How far a foot's ground may sit above the body's (m).
FOOT_GROUND_SPREAD_M = 0.05
#: A flight is ballistic when its COM's mean vertical acceleration is below this (m/s^2).
BALLISTIC_ACCEL_MPS2 = -0.5 * 9.81
#: The longest plausible swing of one foot (s).
MAX_SWING_S = 1.0


def rolling_percentile(values: np.ndarray, window: int, circular: bool) -> np.ndarray:
    """(T,) the ``GROUND_PERCENTILE`` of ``values`` (T,) over a centred window of ``window``
    frames (wrapped for a circular sequence; cut at the ends otherwise)."""
    n = len(values)
    if window >= n:
        return np.full(n, np.percentile(values, GROUND_PERCENTILE))
    half = window // 2
    out = np.empty(n)
    for i in range(n):
        if circular:
            part = values[np.arange(i - half, i + half + 1) % n]
        else:
            part = values[max(0, i - half) : i + half + 1]
        out[i] = np.percentile(part, GROUND_PERCENTILE)
    return out


def ground_heights_m(
    points_z_m: np.ndarray, dt_s: float, loop: bool
) -> tuple[np.ndarray, np.ndarray]:
    """The ground under the body (T,) and under each foot (T, F) (module docstring).

    Args:
        points_z_m: (T, F, K) contact-point heights in the clip's frame.
        dt_s: frame time.
        loop: the last frame repeats the first (left out of the percentiles).
    """
    window = max(1, round(GROUND_WINDOW_S / dt_s))
    # A loop's last frame repeats its first: out of a rolling window, kept in a whole-clip one.
    n = len(points_z_m) - 1 if loop and window < len(points_z_m) else len(points_z_m)
    lowest = points_z_m[:n].min(axis=2)  # (n, F)
    body = rolling_percentile(lowest.min(axis=1), window, loop)
    feet = np.stack([rolling_percentile(col, window, loop) for col in lowest.T], axis=1)
    feet = np.clip(feet, body[:, None], body[:, None] + FOOT_GROUND_SPREAD_M)
    if n < len(points_z_m):
        body, feet = np.r_[body, body[:1]], np.vstack([feet, feet[:1]])
    return body, feet


def implausible_flights(
    contact: np.ndarray, com_vel_mps: np.ndarray, dt_s: float, loop: bool
) -> list[tuple[int, int, float]]:
    """Flights (first frame, frames, mean vertical COM acceleration m/s^2) that are not
    ballistic (module docstring)."""
    n = len(contact) - 1 if loop else len(contact)
    vz = com_vel_mps[:n, 2]
    out = []
    for start, length, touching in boolean_runs(contact[:n].any(axis=1), loop):
        if touching or length == n:
            continue
        # Inner frames of the run where there are three or more (the bracketing frames
        # carry the push-off and the landing).
        a, b = (start + 1, start + length - 2) if length >= 3 else (start, start + length - 1)
        if b <= a:
            a, b = start - 1, start + length
        accel = (vz[b % n] - vz[a % n]) / ((b - a) * dt_s)
        if accel > BALLISTIC_ACCEL_MPS2:
            out.append((int(start), int(length), float(accel)))
    return out


def long_swings(contact: np.ndarray, dt_s: float, loop: bool) -> list[tuple[int, int, int]]:
    """Swings (foot, first frame, frames) longer than ``MAX_SWING_S`` or a whole loop."""
    n = len(contact) - 1 if loop else len(contact)
    limit = MAX_SWING_S / dt_s
    # A loop's foot without any stance in its cycle swings forever.
    return [
        (foot, start, length)
        for foot in range(contact.shape[1])
        for start, length, touching in boolean_runs(contact[:n, foot], loop)
        if not touching and (length > limit or (loop and length == n))
    ]


def contact_issues(
    name: str, contact: np.ndarray, com_vel_mps: np.ndarray, dt_s: float, loop: bool
) -> list[str]:
    """Warnings naming the frames where the contacts look implausible (empty: none)."""
    sides = ("left", "right")
    issues = [
        f"{name}: frames {s}-{s + k - 1} ({s * dt_s:.2f}-{(s + k - 1) * dt_s:.2f} s): no foot "
        f"down but the COM is not falling (mean vertical acceleration {a:+.1f} m/s^2): a "
        "false flight? (raise height_threshold_m / speed_threshold_mps)"
        for s, k, a in implausible_flights(contact, com_vel_mps, dt_s, loop)
    ]
    issues += [
        f"{name}: frames {s}-{s + k - 1} ({s * dt_s:.2f}-{(s + k - 1) * dt_s:.2f} s): the "
        f"{sides[f] if f < 2 else f} foot is in the air for {k * dt_s:.2f} s (> {MAX_SWING_S} s)"
        for f, s, k in long_swings(contact, dt_s, loop)
    ]
    return issues
