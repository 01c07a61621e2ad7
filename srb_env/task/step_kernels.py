"""The env's per-step work, composed from the task's kernels into single compiled calls.

Called one function at a time from Python, the task's pure functions were ~20 calls per
simulation step and ~10 more per policy step, most of the env's cost (docs/benchmarks.md);
composed here they are one dispatch each:

* :func:`substep_inputs`, every simulation step (120 Hz), turns the reference time, the
  action and the state into the contact QP's inputs:

  1. the reference at tau (:func:`srb_env.task.reference_track.sample_track`) and each
     foot's reference landing state at its next touch-down (``landing_states``);
  2. the landing goals, eq. 4 and eq. 1 (:func:`srb_env.task.feet.swing_goals`), and the
     feet's step, eq. 2-3 (``advance_feet``): the reference's contact flags set the stance;
  3. the toe/heel points on the terrain and its normals there (``contact_points_into``),
     and the active (stance) flags per point;
  4. the PD law's desired acceleration towards the tracking target
     (:func:`srb_env.sim.srb_sim.pd_acceleration`), with target velocity = the
     reference's plus the action's offsets.

* :func:`step_outputs`, every policy step (60 Hz): the observation
  (:func:`srb_env.task.observation.observation_vector`) and the reward terms
  (:func:`srb_env.task.reward.reward_terms`) at the new state.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from srb_env.reference.playback import sample_track
from srb_env.sim.srb_sim import pd_acceleration
from srb_env.task.feet import advance_feet, contact_points_into, foot_points_xy, swing_goals
from srb_env.task.observation import observation_vector
from srb_env.task.reference_track import landing_states
from srb_env.task.reward import reward_terms
from srb_env.terrain import surface_point


@njit(cache=True)
def tracking_target(
    ref_com_pos_m: np.ndarray,
    position_m: np.ndarray,
    anchor_body: bool,
    surface_code: int,
    surface_params: np.ndarray,
    surface_grid_m: np.ndarray,
) -> np.ndarray:
    """(3,) the COM position the PD law and the reward track (world frame, m).

    ``anchor_body`` False ("world"): the reference COM lifted by the terrain under it.
    True ("body"): the reference COM's height over the terrain at the SRB's own (x, y)
    (the clip's absolute path is not tracked; see ``SRBTrackEnv``'s ``reference_anchor``).
    """
    out = ref_com_pos_m.copy()
    if anchor_body:
        out[0], out[1] = position_m[0], position_m[1]
    ground = surface_point(surface_code, surface_params, surface_grid_m, out[0], out[1])[0]
    out[2] += ground
    return out


@njit(cache=True)
def substep_inputs(
    tau_s: float,
    touchdowns_s: np.ndarray,
    ref_dt_s: float,
    ref_period_s: float,
    ref_loop: bool,
    ref_linear: np.ndarray,
    ref_rot: np.ndarray,
    ref_deltas: np.ndarray,
    ref_cycle_offset_m: np.ndarray,
    ref_contact: np.ndarray,
    ref_foot_pos_m: np.ndarray,
    ref_foot_yaw_rad: np.ndarray,
    contact_offsets_m: np.ndarray,
    surface_code: int,
    surface_params: np.ndarray,
    surface_grid_m: np.ndarray,
    anchor_body: bool,
    kp: float,
    kd: float,
    acc_limit: float,
    feet_transition: np.ndarray,
    feet_periodic: np.ndarray,
    position_m: np.ndarray,
    rotation: np.ndarray,
    linear_velocity_mps: np.ndarray,
    angular_velocity_radps: np.ndarray,
    landing_xy_m: np.ndarray,
    velocity_offset: np.ndarray,
    feet_particles: np.ndarray,
    feet_stance: np.ndarray,
    points_m: np.ndarray,
    normals: np.ndarray,
    active: np.ndarray,
) -> np.ndarray:
    """Advance the feet by one step and return the QP's desired acceleration (6,).

    Args:
        tau_s: reference time tau (s).
        touchdowns_s: (F,) each foot's next touch-down time (inf: none ahead).
        ref_dt_s ... ref_foot_yaw_rad: the reference (``ReferenceTrack.arrays``): frame
            time, period, loop flag, packed lerped signals, orientations (T, 3, 3),
            rotation increments, cycle offset (3,), contact flags (T, F), feet (T, F, 3)
            and headings (T, F).
        contact_offsets_m: (F, K, 3) toe/heel offsets in each foot's heading frame (m).
        surface_code, surface_params, surface_grid_m: the terrain's ``surface``.
        anchor_body: the ``reference_anchor`` is "body" (see :func:`tracking_target`).
        kp, kd, acc_limit: PD gains (1/s^2, 1/s) and clamp (m/s^2, rad/s^2).
        feet_transition, feet_periodic: the feet filter's step Phi (2, 2) and its angle
            flags (3F,).
        position_m, rotation, linear_velocity_mps, angular_velocity_radps: SRB state.
        landing_xy_m: (F, 2) the action's landing offsets (heading frame, m).
        velocity_offset: (6,) the action's velocity offsets, world frame (m/s, rad/s).
        feet_particles: (F, 3, 2) the feet filter's state, advanced in place.
        feet_stance: (F,) bool, receives the stance flags of this step.
        points_m, normals: (F*K, 3) receive the contact points on the terrain and the
            normals there.
        active: (F*K,) bool, receives the stance flag per point.

    Returns:
        (6,) desired (dv/dt, dw/dt), world frame.
    """
    n_feet = ref_foot_yaw_rad.shape[1]
    row, ref_rotation, frame, _ = sample_track(
        tau_s,
        ref_dt_s,
        ref_period_s,
        ref_loop,
        ref_linear,
        ref_rot,
        ref_deltas,
        ref_cycle_offset_m,
        n_feet,
    )
    ref_com = row[0:3]
    landing_pos, landing_yaw = landing_states(
        touchdowns_s,
        tau_s,
        ref_dt_s,
        ref_period_s,
        ref_loop,
        ref_foot_pos_m,
        ref_foot_yaw_rad,
        ref_cycle_offset_m,
    )
    goals = swing_goals(
        position_m,
        math.atan2(rotation[1, 0], rotation[0, 0]),
        landing_xy_m,
        ref_com,
        math.atan2(ref_rotation[1, 0], ref_rotation[0, 0]),
        landing_pos,
        landing_yaw,
    )
    feet_stance[:] = ref_contact[frame]
    advance_feet(feet_particles, feet_stance, goals, feet_transition, feet_periodic)
    contact_points_into(
        feet_particles[:, :2, 0],
        feet_particles[:, 2, 0],
        contact_offsets_m,
        surface_code,
        surface_params,
        surface_grid_m,
        points_m,
        normals,
    )
    per_foot = contact_offsets_m.shape[1]
    for i in range(active.shape[0]):
        active[i] = feet_stance[i // per_foot]
    target_velocity = np.empty(6)
    target_velocity[0:3] = row[3:6]
    target_velocity[3:6] = row[6:9]
    target_velocity += velocity_offset
    target = tracking_target(
        ref_com, position_m, anchor_body, surface_code, surface_params, surface_grid_m
    )
    return pd_acceleration(
        position_m,
        rotation,
        linear_velocity_mps,
        angular_velocity_radps,
        target,
        ref_rotation,
        target_velocity,
        kp,
        kd,
        acc_limit,
    )


@njit(cache=True)
def step_outputs(
    position_m: np.ndarray,
    rotation: np.ndarray,
    linear_velocity_mps: np.ndarray,
    angular_velocity_radps: np.ndarray,
    feet_particles: np.ndarray,
    contact_offsets_m: np.ndarray,
    ref_com_pos_m: np.ndarray,
    ref_rotation: np.ndarray,
    ref_com_vel_mps: np.ndarray,
    ref_ang_vel_radps: np.ndarray,
    ref_foot_pos_m: np.ndarray,
    ref_foot_yaw_rad: np.ndarray,
    ref_contact: np.ndarray,
    phase_rad: float,
    surface_code: int,
    surface_params: np.ndarray,
    surface_grid_m: np.ndarray,
    anchor_body: bool,
    reward_weights: np.ndarray,
) -> tuple[np.ndarray, tuple[float, float, float, float, float, float, float]]:
    """The observation (OBS_DIM,) float32 and the reward terms (``RewardTerms`` fields).

    Args:
        position_m, rotation, linear_velocity_mps, angular_velocity_radps: SRB state.
        feet_particles: (F, 3, 2) the feet filter's state (``FootState.particles``).
        contact_offsets_m: (F, K, 3) toe/heel offsets (m).
        ref_com_pos_m ... ref_contact: the reference at tau (``ReferenceState`` fields:
            COM (3,), orientation (3, 3), velocities (3,), feet (F, 3), headings (F,),
            contact flags (F,)).
        phase_rad: psi (rad).
        surface_code, surface_params, surface_grid_m: the terrain's ``surface``.
        anchor_body: the ``reference_anchor`` is "body" (see :func:`tracking_target`).
        reward_weights: ``RewardWeights.array``.
    """
    foot_xy, foot_yaw = feet_particles[:, :2, 0], feet_particles[:, 2, 0]
    ref_yaw = math.atan2(ref_rotation[1, 0], ref_rotation[0, 0])
    obs = observation_vector(
        position_m,
        rotation,
        linear_velocity_mps,
        angular_velocity_radps,
        foot_xy,
        feet_particles[:, :2, 1],
        foot_yaw,
        phase_rad,
        ref_yaw,
        surface_code,
        surface_params,
        surface_grid_m,
    )
    terms = reward_terms(
        position_m,
        rotation,
        linear_velocity_mps,
        angular_velocity_radps,
        foot_points_xy(foot_xy, foot_yaw, contact_offsets_m),
        tracking_target(
            ref_com_pos_m, position_m, anchor_body, surface_code, surface_params, surface_grid_m
        ),
        ref_rotation,
        ref_com_vel_mps,
        ref_ang_vel_radps,
        foot_points_xy(ref_foot_pos_m[:, :2], ref_foot_yaw_rad, contact_offsets_m),
        ref_contact,
        reward_weights,
    )
    return obs, terms
