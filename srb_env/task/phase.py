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
* ballistic flight (``ballistic_flight``, ours, off by default): while the reference has
  no foot in stance, the body flies ballistically whatever the policy does, so the clock
  is set to bring the reference's next touch-down to the moment the body comes down to
  the reference's landing height (:func:`ballistic_flight_scale`), in place of the two
  rules above. Without it a stride rule that reads the body's horizontal speed runs the
  flight at another rate than gravity does, and a body that lands before its reference
  finds both feet still in swing.
* standing stance (``stance_ahead_gain``, ours, 1 by default: the signed stride rule as
  it is): while every reference foot is planted, a body ahead of its reference has no
  foot to place in front of it and drifts away from its feet for as long as the stance
  lasts; the signed stride rule's beta is multiplied by this gain then, so the clip's
  stance ends sooner, before the feet are left far behind the COM.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit
from numba.extending import register_jitable

from srb_env.compiled import inner_kernel

#: Supplement eq. 5: "beta ... is experimentally set to 0.4".
DEFAULT_BETA = 0.4
#: Supplement section 2: late-contact threshold (m) on the COM height above the reference.
LATE_THRESHOLD_M = 0.05
#: Supplement section 2: early-contact threshold (m) on the COM height below the reference.
EARLY_THRESHOLD_M = 0.1


class PhaseParams(NamedTuple):
    """Parameters of the phase adjustment (a record the compiled :func:`phase_rate` reads
    by name; :meth:`checked` validates).

    Attributes:
        beta: stride-adjustment weight of eq. 5 (s^2/m^2), >= 0.
        late_threshold_m: COM height above the reference at a scheduled touch-down
            beyond which the contact is late (m), >= 0.
        early_threshold_m: COM height below the reference before a touch-down beyond
            which the contact is early (m), >= 0.
        late_scale: rate factor for a late contact (supplement: 1/2), > 0.
        early_scale: rate factor for an early contact (supplement: 2), > 0.
        signed_stride: False for eq. 5 as printed; True for the signed stride rule of
            :func:`signed_stride_scale` (beta then dimensionless), which lets the clock
            run slower as well as faster, so strides keep the clip's length.
        stance_ahead_gain: with ``signed_stride``, the factor on beta while every
            reference foot is planted and the body is ahead of its reference (dv_f > 0),
            >= 0; 1 is the rule as it is.
        ballistic_flight: True: through the reference's flights the clock follows the
            body's ballistic fall (:func:`ballistic_flight_scale`) instead.
    """

    beta: float = DEFAULT_BETA
    late_threshold_m: float = LATE_THRESHOLD_M
    early_threshold_m: float = EARLY_THRESHOLD_M
    late_scale: float = 0.5
    early_scale: float = 2.0
    stance_ahead_gain: float = 1.0
    signed_stride: bool = False
    ballistic_flight: bool = False

    def checked(self) -> PhaseParams:
        """The same parameters as floats, validated.

        Raises:
            ValueError: a negative or non-finite threshold or weight, or a non-positive
                factor (the message names it).
        """
        for name in ("signed_stride", "ballistic_flight"):
            if not isinstance(getattr(self, name), bool | np.bool_):
                raise TypeError(f"phase_params.{name} must be a bool, got {getattr(self, name)!r}")
        values = PhaseParams(
            *(float(v) for v in self[:-2]), bool(self.signed_stride), bool(self.ballistic_flight)
        )
        for name in ("beta", "late_threshold_m", "early_threshold_m", "stance_ahead_gain"):
            value = getattr(values, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"phase_params.{name} must be finite and >= 0, got {value}")
        for name in ("late_scale", "early_scale"):
            value = getattr(values, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"phase_params.{name} must be finite and > 0, got {value}")
        return values


@inner_kernel
def stride_scale(speed_error_mps: float, mean_speed: float, beta: float = DEFAULT_BETA) -> float:
    """Eq. 5: the phase-rate factor ``1 + beta * dv * v_bar`` (dimensionless, >= 1).

    Args:
        speed_error_mps: dv = ||v - v_hat||, simulated minus reference COM velocity (m/s).
        mean_speed: v_bar, the reference's mean speed (m/s), see
            :func:`srb_env.reference.schedule.mean_speed_mps`.
        beta: the weight (s^2/m^2).
    """
    return 1.0 + beta * speed_error_mps * mean_speed


#: Speeds below which the signed stride rule measures the speed error against this one
#: instead of the clip's mean speed (m/s): in-place clips (a jump) keep a finite gain.
MIN_STRIDE_SPEED_MPS = 0.7
#: The signed stride rule's factor stays within these (the contact-timing factors').
STRIDE_SCALE_BOUNDS = (0.5, 2.0)


@inner_kernel
def signed_stride_scale(
    forward_error_mps: float, mean_speed: float, beta: float = DEFAULT_BETA
) -> float:
    """The signed stride rule: ``1 + beta * dv_f / max(v_bar, 0.7 m/s)``, within [0.5, 2].

    ``dv_f`` is the simulated minus the reference COM velocity along the reference's
    heading: a body that moves faster than the clip plays it faster, one held back
    plays it slower, so the strides stay the clip's (eq. 5 as printed can only speed
    the clock up). Dimensionless ``beta``.
    """
    scale = 1.0 + beta * forward_error_mps / max(mean_speed, MIN_STRIDE_SPEED_MPS)
    return min(max(scale, STRIDE_SCALE_BOUNDS[0]), STRIDE_SCALE_BOUNDS[1])


@inner_kernel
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
    if touchdown_due and height_error_m > params.late_threshold_m:
        return params.late_scale
    if awaiting_touchdown and height_error_m < -params.early_threshold_m:
        return params.early_scale
    return 1.0


@inner_kernel
def ballistic_flight_scale(
    height_error_m: float,
    vertical_velocity_mps: float,
    reference_vertical_velocity_mps: float,
    time_to_touchdown_s: float,
    gravity_mps2: float,
) -> float:
    """The phase rate through a flight that lands the reference when the body lands.

    The reference's landing height is its COM height now advanced ballistically by the
    reference time left to its touch-down (``v_hat_z T - g T^2 / 2``); the body reaches
    it at the later root t of ``e + v_z t - g t^2 / 2 = v_hat_z T - g T^2 / 2`` (e the
    height error), and the rate is T / t within the stride rule's bounds [0.5, 2]: the
    upper bound when the body is already below that height and falling, or cannot rise
    to it.

    Args:
        height_error_m: e = y - y_hat, the COM height minus the reference's (m).
        vertical_velocity_mps: the body's COM vertical velocity (m/s).
        reference_vertical_velocity_mps: the reference's (m/s).
        time_to_touchdown_s: T, reference time to the reference's next touch-down (s), > 0.
        gravity_mps2: g (m/s^2), > 0.
    """
    left = time_to_touchdown_s
    rise_m = reference_vertical_velocity_mps * left - 0.5 * gravity_mps2 * left * left
    above_body_m = rise_m - height_error_m  # the landing height over the body's now
    v = vertical_velocity_mps
    disc = v * v - 2.0 * gravity_mps2 * above_body_m
    low, high = STRIDE_SCALE_BOUNDS
    if disc <= 0.0:
        return high
    fall_s = (v + math.sqrt(disc)) / gravity_mps2
    if fall_s * high <= left:
        return high
    return max(left / fall_s, low)


class PhaseInputs(NamedTuple):
    """What the phase rate of one policy step depends on (see :func:`phase_rate`).

    Attributes:
        linear_velocity_mps: (3,) simulated COM velocity (m/s).
        height_error_m: y - y_hat (m), see :func:`contact_timing_scale`.
        touchdowns_s: (F,) each foot's next touch-down time (inf: none ahead).
        window_s: the policy step (s) at reference rate.
        mean_speed_mps: v_bar (m/s).
        gravity_mps2: g (m/s^2), for the ballistic flight rule.
    """

    linear_velocity_mps: np.ndarray
    height_error_m: float
    touchdowns_s: np.ndarray
    window_s: float
    mean_speed_mps: float
    gravity_mps2: float


@register_jitable
def phase_inputs(
    body,
    reference,
    touchdowns_s: np.ndarray,
    ground_height_m: float,
    window_s: float,
    mean_speed_mps: float,
    gravity_mps2: float,
) -> PhaseInputs:
    """The :class:`PhaseInputs` of the coming policy step.

    Plain Python that numba compiles inside a kernel that calls it (``register_jitable``):
    the task's Python step and the compiled env step (:mod:`srb_env.envs.compiled_step`)
    build the inputs with this one function.

    Args:
        body: the SRB state (a :class:`srb_env.sim.rigid_body.StateRecord`).
        reference: the reference now (``com_pos_m`` is read: y_hat is its z).
        touchdowns_s: (F,) each foot's next touch-down time (inf: none ahead).
        ground_height_m: the terrain's height under the COM (m).
        window_s: the policy step (s).
        mean_speed_mps: v_bar (m/s).
        gravity_mps2: g (m/s^2).
    """
    height_m = body.position_m[2] - ground_height_m  # y, above the terrain under the COM
    return PhaseInputs(
        body.linear_velocity_mps,
        height_m - reference.com_pos_m[2],
        touchdowns_s,
        window_s,
        mean_speed_mps,
        gravity_mps2,
    )


@njit(cache=True)
def phase_rate(inputs: PhaseInputs, reference, params: PhaseParams) -> float:
    """dpsi/dt over the reference's for the coming policy step: eq. 5 times section 2's
    contact-timing factor (with ``ballistic_flight``, the ballistic rate through the
    reference's flights instead; with ``signed_stride``, ``stance_ahead_gain`` on beta
    while ahead in a standing stance).

    Args:
        inputs: the simulated side (velocity, height error, touch-down schedule).
        reference: the reference now (a :class:`srb_env.sim.reference_clock.ReferenceState`:
            ``time_s``, ``com_vel_mps``, ``contact`` are read).
        params: the adjustment's parameters.
    """
    touchdowns_s = inputs.touchdowns_s
    if params.ballistic_flight and inputs.gravity_mps2 > 0.0:
        in_flight, next_touchdown_s = True, math.inf
        for j in range(touchdowns_s.shape[0]):
            in_flight &= not reference.contact[j]
            next_touchdown_s = min(next_touchdown_s, touchdowns_s[j])
        if in_flight and math.isfinite(next_touchdown_s):
            return ballistic_flight_scale(
                inputs.height_error_m,
                inputs.linear_velocity_mps[2],
                reference.com_vel_mps[2],
                next_touchdown_s - reference.time_s,
                inputs.gravity_mps2,
            )
    dv = np.empty(3)
    dv_sq = 0.0
    for i in range(3):  # (element loops compile faster than array expressions)
        dv[i] = inputs.linear_velocity_mps[i] - reference.com_vel_mps[i]
        dv_sq += dv[i] * dv[i]
    if params.signed_stride:
        yaw = math.atan2(reference.rot[1, 0], reference.rot[0, 0])
        forward = dv[0] * math.cos(yaw) + dv[1] * math.sin(yaw)
        beta = params.beta
        if forward > 0.0 and reference.contact.all():  # ahead in a standing stance
            beta *= params.stance_ahead_gain
        rate = signed_stride_scale(forward, inputs.mean_speed_mps, beta)
    else:
        rate = stride_scale(math.sqrt(dv_sq), inputs.mean_speed_mps, params.beta)
    window_end = reference.time_s + rate * inputs.window_s
    due = awaiting = False
    for j in range(touchdowns_s.shape[0]):
        due |= touchdowns_s[j] < window_end
        awaiting |= not reference.contact[j] and math.isfinite(touchdowns_s[j])
    return rate * contact_timing_scale(inputs.height_error_m, due, awaiting, params)
