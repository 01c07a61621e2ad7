"""What the task reads off the simulation after each policy step, in one compiled call:
the observation (:func:`srb_env.task.observation.observation_vector`) and the reward
terms (:func:`srb_env.task.reward.reward_terms`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from srb_env.sim.feet import FeetState, foot_points_xy
from srb_env.sim.reference_clock import ReferenceState
from srb_env.sim.rigid_body import StateRecord
from srb_env.task.observation import observation_vector
from srb_env.task.reward import RewardTerms, RewardWeights, reward_terms
from srb_env.terrain import Surface


@njit(cache=True)
def step_outputs(
    body: StateRecord,
    feet: FeetState,
    reference: ReferenceState,
    tracking_com_pos_m: np.ndarray,
    target_heading_rad: float,
    contact_offsets_m: np.ndarray,
    surface: Surface,
    weights: RewardWeights,
) -> tuple[np.ndarray, RewardTerms]:
    """The observation (OBS_DIM,) float32 and the reward terms at the current state.

    Args:
        body: the SRB state.
        feet: the filtered feet.
        reference: the reference at tau.
        tracking_com_pos_m: (3,) the simulation's tracking target (reward's p_hat).
        target_heading_rad: the heading the character should face (rad).
        contact_offsets_m: (F, K, 3) toe/heel offsets (m).
        surface: the terrain.
        weights: the reward weights.
    """
    particles = feet.particles
    obs = observation_vector(body, feet, reference.phase_rad, target_heading_rad, surface)
    terms = reward_terms(
        body,
        foot_points_xy(particles[:, :2, 0], particles[:, 2, 0], contact_offsets_m),
        reference,
        tracking_com_pos_m,
        foot_points_xy(reference.foot_pos_m[:, :2], reference.foot_yaw_rad, contact_offsets_m),
        target_heading_rad,
        weights,
    )
    return obs, terms
