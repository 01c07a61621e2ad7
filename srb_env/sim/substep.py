"""The inputs of one contact-QP step, composed into one compiled call.

Every simulation step (120 Hz), :func:`substep_inputs` turns the reference time, the
control and the state into the contact QP's inputs:

1. the reference at tau (:func:`srb_env.reference.playback.sample_track`) and each
   foot's reference landing state at its next touch-down (``landing_states``);
2. the landing goals, eq. 4 and eq. 1 (:func:`srb_env.sim.feet.swing_goals`), moved by
   the capture term with ``capture_gain`` > 0 (:func:`capture_shift`), and the feet's
   step, eq. 2-3 (``advance_feet``): the reference's contact flags set the stance;
3. the toe/heel points on the terrain and its normals there (``place_contact_points``),
   and the active (stance) flags per point;
4. the PD law's desired acceleration towards the tracking target
   (:func:`srb_env.sim.srb_sim.pd_acceleration`), with target velocity = the
   reference's plus the control's offsets.

Called one function at a time from Python these were ~20 calls per simulation step;
composed here they are one (docs/benchmarks.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.reference.playback import PlaybackTable, sample_track
from srb_env.sim.feet import (
    ContactGeometry,
    FeetFilter,
    FeetState,
    advance_feet,
    place_contact_points,
    swing_goals,
)
from srb_env.sim.reference_clock import (
    Anchor,
    anchor_point,
    anchor_rotation,
    anchor_vector,
    anchor_yaw,
    landing_states,
)
from srb_env.sim.rigid_body import StateRecord
from srb_env.sim.srb_sim import PdGains, pd_acceleration
from srb_env.spatial import heading_rad, wrap_angle_one
from srb_env.terrain import Surface, surface_point


class Control(NamedTuple):
    """What the simulation takes each policy step, in physical units.

    Attributes:
        landing_xy_m: (F, 2) per foot landing offset a_s of eq. 1 (heading frame, m).
        velocity_offset: (6,) offsets of the desired COM linear (m/s) and SRB angular
            (rad/s) velocity, world frame.
        phase_rate: dpsi/dt over the reference's for this step (section 2, eq. 5).
        heading_rad: a heading command (rad about world z) the "root" anchor turns the
            reference towards (``SimConfig.steer_lead_deg``), or NaN for none.
    """

    landing_xy_m: np.ndarray
    velocity_offset: np.ndarray
    phase_rate: float
    heading_rad: float = math.nan


class SubstepConstants(NamedTuple):
    """What :func:`substep_inputs` reads besides the state, fixed between configurations.

    Attributes:
        reference: the reference's playback table.
        surface: the terrain.
        contact_offsets_m: (F, K, 3) toe/heel offsets in each foot's heading frame (m).
        gains: the PD law's gains.
        feet_filter: the swing-foot filter for one simulation step.
        pull_radius_m: how far the tracked COM may lie horizontally from the SRB's
            (m; see :func:`tracking_target`): inf for the "world" and "root" anchors,
            ``SimConfig.path_pull_m`` for "body".
        capture_s_per_sqrt_m: ``capture_gain / sqrt(g)`` (s/m^0.5): times the square
            root of the reference COM height, the capture-point time of
            :func:`capture_shift` (0: eq. 1 as printed).
        takeoff_yaw_gain: c of :func:`takeoff_yaw_rate` (0: the PD law as printed).
    """

    reference: PlaybackTable
    surface: Surface
    contact_offsets_m: np.ndarray
    gains: PdGains
    feet_filter: FeetFilter
    pull_radius_m: float
    capture_s_per_sqrt_m: float
    takeoff_yaw_gain: float


#: Touch-downs nearer than this (s of reference time) set no take-off yaw rate: the rate
#: to reach them would be unbounded.
TAKEOFF_MIN_AHEAD_S = 0.05


@njit(cache=True)
def takeoff_yaw_rate(
    ref_rate_radps: float,
    yaw_rad: float,
    yaw_at_touchdown_rad: float,
    time_to_touchdown_s: float,
    gain: float,
) -> float:
    """The PD law's target yaw rate (rad/s) under the take-off yaw rule
    (``SimConfig.takeoff_yaw_gain``): ``ref_rate_radps`` blended by ``gain`` towards the
    rate that turns ``yaw_rad`` to ``yaw_at_touchdown_rad`` (the reference's heading at
    the next touch-down) in ``time_to_touchdown_s``; the reference's rate itself for a
    touch-down nearer than ``TAKEOFF_MIN_AHEAD_S`` or none ahead (inf)."""
    if not time_to_touchdown_s > TAKEOFF_MIN_AHEAD_S or math.isinf(time_to_touchdown_s):
        return ref_rate_radps
    error = wrap_angle_one(yaw_at_touchdown_rad - yaw_rad)
    return (1.0 - gain) * ref_rate_radps + gain * error / time_to_touchdown_s


@njit(cache=True)
def tracking_target(
    ref_com_pos_m: np.ndarray, position_m: np.ndarray, pull_radius_m: float, surface: Surface
) -> np.ndarray:
    """(3,) the COM position the PD law and the reward track (world frame, m).

    The reference COM, its horizontal offset from the SRB's COM shortened to at most
    ``pull_radius_m``, lifted by the terrain under it. inf ("world"): the reference COM
    itself. 0 ("body"): the SRB's own (x, y), so the clip's absolute path is not tracked.
    In between, a drifted SRB is pulled back to the clip's path by at most ``kp *
    pull_radius_m`` (m/s^2) and returns at about ``kp * pull_radius_m / kd`` (m/s),
    where the world anchor's pull grows with the offset (docs/robustness.md, "A pull to
    the clip's path").
    """
    out = ref_com_pos_m.copy()
    dx, dy = out[0] - position_m[0], out[1] - position_m[1]
    offset_m = math.hypot(dx, dy)
    if offset_m > pull_radius_m:
        scale = pull_radius_m / offset_m
        out[0], out[1] = position_m[0] + scale * dx, position_m[1] + scale * dy
    out[2] += surface_point(surface, out[0], out[1])[0]
    return out


@njit(cache=True)
def capture_shift(
    goals: np.ndarray, body: StateRecord, ref_velocity_mps: np.ndarray, time_s: float
) -> None:
    """Shift the landing goals (F, 3) in place by ``time_s (v - v_hat)_xy`` (m, world).

    A linear inverted pendulum of height h moving at a velocity error dv comes to rest
    over a foot placed dv sqrt(h / g) beyond its nominal spot (the capture point); with
    ``time_s = k sqrt(h / g)`` the swing foot aims that far along the error, so a pushed
    body steps under itself instead of leaving the foot where the clip would put it.
    """
    for i in range(2):
        shift = time_s * (body.linear_velocity_mps[i] - ref_velocity_mps[i])
        for j in range(goals.shape[0]):
            goals[j, i] += shift


@njit(cache=True)
def _takeoff_target_yaw_rate(
    ref_rate_radps: float,
    tau_s: float,
    touchdowns_s: np.ndarray,
    table: PlaybackTable,
    anchor: Anchor,
    body: StateRecord,
    stance: np.ndarray,
    gain: float,
) -> float:
    """:func:`takeoff_yaw_rate` towards the anchored reference's heading at the earliest
    next touch-down, while a foot is planted; ``ref_rate_radps`` otherwise."""
    planted = False
    for j in range(stance.shape[0]):
        planted = planted or stance[j]
    next_touchdown_s = np.inf
    for j in range(touchdowns_s.shape[0]):
        if tau_s < touchdowns_s[j] < next_touchdown_s:
            next_touchdown_s = touchdowns_s[j]
    if not planted or math.isinf(next_touchdown_s):
        return ref_rate_radps
    _, touchdown_rotation, _, _ = sample_track(next_touchdown_s, table)
    return takeoff_yaw_rate(
        ref_rate_radps,
        heading_rad(body.rotation),
        heading_rad(anchor_rotation(anchor, touchdown_rotation)),
        next_touchdown_s - tau_s,
        gain,
    )


@njit(cache=True)
def substep_inputs(
    tau_s: float,
    touchdowns_s: np.ndarray,
    constants: SubstepConstants,
    anchor: Anchor,
    body: StateRecord,
    control: Control,
    feet: FeetState,
    contacts: ContactGeometry,
) -> np.ndarray:
    """Advance the feet by one step, place the contacts, and return the QP's desired
    acceleration (6,) (dv/dt, dw/dt), world frame.

    Args:
        tau_s: reference time tau (s).
        touchdowns_s: (F,) each foot's next touch-down time (inf: none ahead).
        constants: reference, terrain, contact offsets, gains, feet filter, anchor mode.
        anchor: where the reference is moved this step (``NO_ANCHOR`` but for the "root"
            reference anchor).
        body: the SRB state.
        control: the policy step's control (landing offsets, velocity offsets).
        feet: the feet, advanced in place; their stance flags set from the reference.
        contacts: receives the contact points, normals and active flags.
    """
    table = constants.reference
    row, clip_rotation, frame, _ = sample_track(tau_s, table)
    ref_com = anchor_point(anchor, row[0:3])
    ref_rotation = anchor_rotation(anchor, clip_rotation)
    clip_landing_pos, clip_landing_yaw = landing_states(touchdowns_s, tau_s, table)
    landing_pos = np.empty_like(clip_landing_pos)
    landing_yaw = np.empty_like(clip_landing_yaw)
    for j in range(landing_pos.shape[0]):
        point = anchor_point(anchor, clip_landing_pos[j])
        for i in range(landing_pos.shape[1]):  # (element loops compile faster than slices)
            landing_pos[j, i] = point[i]
        landing_yaw[j] = anchor_yaw(anchor, clip_landing_yaw[j])
    goals = swing_goals(
        body.position_m,
        heading_rad(body.rotation),
        control.landing_xy_m,
        ref_com,
        heading_rad(ref_rotation),
        landing_pos,
        landing_yaw,
    )
    linear = anchor_vector(anchor, row[3:6])
    if constants.capture_s_per_sqrt_m > 0.0:
        time_s = constants.capture_s_per_sqrt_m * math.sqrt(max(row[2], 0.0))
        capture_shift(goals, body, linear, time_s)
    for j in range(feet.stance.shape[0]):
        feet.stance[j] = table.contact[frame, j]
    advance_feet(feet, goals, constants.feet_filter)
    offsets = constants.contact_offsets_m
    place_contact_points(
        feet.particles[:, :2, 0],
        feet.particles[:, 2, 0],
        offsets,
        constants.surface,
        contacts.points_m,
        contacts.normals,
    )
    per_foot = offsets.shape[1]
    for i in range(contacts.active.shape[0]):
        contacts.active[i] = feet.stance[i // per_foot]
    angular = anchor_vector(anchor, row[6:9])
    if constants.takeoff_yaw_gain > 0.0:
        angular[2] = _takeoff_target_yaw_rate(
            angular[2],
            tau_s,
            touchdowns_s,
            table,
            anchor,
            body,
            feet.stance,
            constants.takeoff_yaw_gain,
        )
    target_velocity = np.empty(6)
    for i in range(3):
        target_velocity[i] = linear[i] + control.velocity_offset[i]
        target_velocity[3 + i] = angular[i] + control.velocity_offset[3 + i]
    target = tracking_target(ref_com, body.position_m, constants.pull_radius_m, constants.surface)
    return pd_acceleration(body, target, ref_rotation, target_velocity, constants.gains)
