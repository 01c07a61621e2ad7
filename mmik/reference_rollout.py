"""A rollout that follows the reference SRB exactly: MMIK's test input and stand-in baseline.

Until a trained policy exists, this is what ``mmik delta`` can take as the baseline of
eq. 6-8 and what ``mmik retarget`` can turn into a full body: every step is
``sample_reference`` at the simulation time (reference time = simulation time, phase =
the reference's phase), on flat ground at z = 0, with no push. The reference's own foot
position (the mean of its contact points) moves during a stance as the heel strikes
and rises; ``hold_stance=True`` holds it at its touch-down value instead, as the
simulation holds a stance foot where it landed.
"""

from __future__ import annotations

import numpy as np

from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.rollout_file import Rollout, motion_meta, one_controller
from srb_env.sim.config import SimConfig
from srb_env.sim.feet import contact_points
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from srb_env.task.config import TaskConfig
from srb_env.terrain import FlatTerrain


def hold_stance_feet(
    contact: np.ndarray, foot_pos_m: np.ndarray, foot_yaw_rad: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Foot positions (N, F, 3) and headings (N, F) held at touch-down through each stance.

    A stance already under way at step 0 is held at its step-0 values.
    """
    pos, yaw = foot_pos_m.copy(), foot_yaw_rad.copy()
    for t in range(1, len(contact)):
        held = contact[t] & contact[t - 1]
        pos[t, held] = pos[t - 1, held]
        yaw[t, held] = yaw[t - 1, held]
    return pos, yaw


def reference_rollout(
    motion: Motion, ref: ReferenceSRB, duration_s: float, dt_s: float, hold_stance: bool = False
) -> Rollout:
    """The reference SRB sampled every ``dt_s`` for ``duration_s`` seconds, as a ``Rollout``.

    Contact forces: the weight m g shared equally, vertically, by the stance feet's
    points (a stand-in; MMIK does not read them).

    Args:
        motion: the clip (for the rollout's identity, ``meta["motion"]``).
        ref: its reference SRB.
        duration_s: length of the rollout (the last step is at or before it), s.
        dt_s: time between steps, s.
        hold_stance: hold stance feet at their touch-down position and heading.

    Raises:
        ValueError: a non-positive duration or time step.
    """
    if not (dt_s > 0 and duration_s >= 0):
        raise ValueError(f"need dt_s > 0 and duration_s >= 0, got {dt_s}, {duration_s}")
    time = np.arange(int(np.floor(duration_s / dt_s + 1e-9)) + 1) * dt_s
    s = sample_reference(ref, time)
    n, (feet, points) = len(time), ref.contact_offsets_m.shape[:2]
    forces = np.zeros((n, feet, points, 3))
    stance_points = points * s.contact.sum(axis=1)
    share = ref.mass_kg * STANDARD_GRAVITY / np.maximum(stance_points, 1)
    forces[..., 2] = (s.contact * share[:, None])[:, :, None]
    foot_pos, foot_yaw = s.foot_pos_m, s.foot_yaw_rad
    if hold_stance:
        foot_pos, foot_yaw = hold_stance_feet(s.contact, foot_pos, foot_yaw)
    points_m, _ = contact_points(foot_pos[..., :2], foot_yaw, ref.contact_offsets_m, FlatTerrain())
    config = {**SimConfig(motion=motion.name).to_dict(), **TaskConfig().to_dict()}
    return Rollout(
        meta={
            "env": {"id": "reference", "config": config},
            "motion": motion_meta(motion, ref),
            "policy": None,
            "dt_s": dt_s,
            "controllers": [{"policy": None, "motion": motion_meta(motion, ref)}],
        },
        time_s=time,
        reference_time_s=time.copy(),
        phase_rad=s.phase_rad,
        com_pos_m=s.com_pos_m,
        rot=s.rot,
        lin_vel_mps=s.com_vel_mps,
        ang_vel_radps=s.ang_vel_radps,
        foot_pos_m=foot_pos,
        foot_yaw_rad=foot_yaw,
        contact=s.contact,
        contact_points_m=points_m.reshape(n, feet, points, 3),
        contact_force_n=forces,
        push_force_n=np.zeros((n, 3)),
        push_point_m=s.com_pos_m.copy(),
        tracking_com_pos_m=s.com_pos_m.copy(),
        tracking_rot=s.rot.copy(),
        **one_controller(time),
    )
