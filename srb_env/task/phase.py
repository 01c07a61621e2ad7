"""Motion phase psi(t) and its adjustment (supplement section 2).

The simulation keeps a *reference time* tau (s), unbounded, that indexes the reference
motion through :func:`srb_env.reference.sample_reference` (psi = 2 pi (tau mod T) / T for
a loop of period T). Each policy step tau advances by ``scale * dt``, where ``scale`` is
the phase rate relative to the reference's, ``(dpsi/dt) / (dpsi_hat/dt)``:

* stride adjustment, eq. 5: ``scale = 1 + beta * dv * v_bar``, dv (m/s) the norm of the
  difference between the simulated and reference COM velocities, v_bar (m/s) the
  reference's mean horizontal speed, beta = 0.4. The supplement gives beta without units;
  we use dv and v_bar in m/s, so beta is in s^2/m^2.
* contact timing: at a scheduled touch-down (one falls inside the coming policy step's
  reference-time window) with the COM more than 0.05 m above the reference's, the contact
  is late and the rate is halved; with the COM more than 0.1 m below the reference's
  while a foot still swings towards its touch-down, the contact is early and the rate is
  doubled. Heights are measured above the terrain under the COM. Both rules are
  re-evaluated every policy step, so a late touch-down is approached at half speed for as
  long as the COM stays high (a gradual delay, as the supplement intends).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from srb_env.reference import ReferenceSRB

#: Supplement eq. 5: "beta ... is experimentally set to 0.4".
DEFAULT_BETA = 0.4
#: Supplement section 2: late-contact threshold (m) on the COM height above the reference.
LATE_THRESHOLD_M = 0.05
#: Supplement section 2: early-contact threshold (m) on the COM height below the reference.
EARLY_THRESHOLD_M = 0.1


@dataclass(frozen=True)
class PhaseParams:
    """Parameters of the phase adjustment.

    Attributes:
        beta: stride-adjustment weight of eq. 5 (s^2/m^2), >= 0.
        late_threshold_m: COM height above the reference at a scheduled touch-down
            beyond which the contact is late (m), >= 0.
        early_threshold_m: COM height below the reference before a touch-down beyond
            which the contact is early (m), >= 0.
        late_scale: rate factor for a late contact (supplement: 1/2).
        early_scale: rate factor for an early contact (supplement: 2).
    """

    beta: float = DEFAULT_BETA
    late_threshold_m: float = LATE_THRESHOLD_M
    early_threshold_m: float = EARLY_THRESHOLD_M
    late_scale: float = 0.5
    early_scale: float = 2.0

    @property
    def values(self) -> tuple[float, float, float, float, float]:
        """The fields in order, as the compiled :func:`phase_rate` takes them."""
        return (
            self.beta,
            self.late_threshold_m,
            self.early_threshold_m,
            self.late_scale,
            self.early_scale,
        )

    def __post_init__(self) -> None:
        for name in ("beta", "late_threshold_m", "early_threshold_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"PhaseParams.{name} must be finite and >= 0, got {value}")
        for name in ("late_scale", "early_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"PhaseParams.{name} must be finite and > 0, got {value}")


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


@njit(cache=True)
def stride_scale(speed_error_mps: float, mean_speed: float, beta: float = DEFAULT_BETA) -> float:
    """Eq. 5: the phase-rate factor ``1 + beta * dv * v_bar`` (dimensionless, >= 1).

    Args:
        speed_error_mps: dv = ||v - v_hat||, simulated minus reference COM velocity (m/s).
        mean_speed: v_bar, the reference's mean speed (m/s), see :func:`mean_speed_mps`.
        beta: the weight (s^2/m^2).
    """
    return 1.0 + beta * speed_error_mps * mean_speed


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
    # cycle the question is asked from (ReferenceTrack reuses answers).
    return (
        base + touchdowns_s[i]
        if i < len(touchdowns_s)
        else (cycle + 1) * period_s + touchdowns_s[0]
    )


def contact_timing_scale(
    height_error_m: float, touchdown_due: bool, awaiting_touchdown: bool, params: PhaseParams
) -> float:
    """Section 2's contact-timing factor on the phase rate.

    Args:
        height_error_m: y - y_hat, the COM height above the terrain minus the reference
            COM height (m).
        touchdown_due: a scheduled touch-down falls within the coming policy step.
        awaiting_touchdown: at least one foot is in swing with a touch-down ahead.
        params: thresholds and factors.

    Returns:
        ``late_scale`` for a late contact, ``early_scale`` for an early one, else 1.
    """
    return timing_scale(height_error_m, touchdown_due, awaiting_touchdown, *params.values)


@njit(cache=True)
def timing_scale(
    height_error_m: float,
    touchdown_due: bool,
    awaiting_touchdown: bool,
    beta: float,
    late_threshold_m: float,
    early_threshold_m: float,
    late_scale: float,
    early_scale: float,
) -> float:
    """The compiled :func:`contact_timing_scale`, on ``PhaseParams.values`` (``beta``
    unused)."""
    if touchdown_due and height_error_m > late_threshold_m:
        return late_scale
    if awaiting_touchdown and height_error_m < -early_threshold_m:
        return early_scale
    return 1.0


@njit(cache=True)
def phase_rate(
    linear_velocity_mps: np.ndarray,
    ref_linear_velocity_mps: np.ndarray,
    mean_speed: float,
    height_error_m: float,
    tau_s: float,
    window_s: float,
    touchdowns_s: np.ndarray,
    ref_contact: np.ndarray,
    beta: float,
    late_threshold_m: float,
    early_threshold_m: float,
    late_scale: float,
    early_scale: float,
) -> float:
    """dpsi/dt over the reference's for the coming policy step: eq. 5 times section 2's
    contact-timing factor.

    Args:
        linear_velocity_mps, ref_linear_velocity_mps: (3,) simulated and reference COM
            velocities (m/s).
        mean_speed: v_bar (m/s).
        height_error_m: y - y_hat (m), see :func:`contact_timing_scale`.
        tau_s: the reference time (s); window_s: the policy step (s) at reference rate.
        touchdowns_s: (F,) each foot's next touch-down time (inf: none ahead).
        ref_contact: (F,) bool, the reference's contact flags at tau.
        beta ... early_scale: ``PhaseParams.values``.
    """
    dv = linear_velocity_mps - ref_linear_velocity_mps
    rate = stride_scale(math.sqrt(np.sum(dv * dv)), mean_speed, beta)
    window_end = tau_s + rate * window_s
    due = awaiting = False
    for j in range(touchdowns_s.shape[0]):
        due |= touchdowns_s[j] < window_end
        awaiting |= not ref_contact[j] and math.isfinite(touchdowns_s[j])
    return rate * timing_scale(
        height_error_m,
        due,
        awaiting,
        beta,
        late_threshold_m,
        early_threshold_m,
        late_scale,
        early_scale,
    )
