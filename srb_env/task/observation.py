"""The observation vector, in the simulated SRB's heading frame (DESIGN, "observation").

The heading frame H has its origin at the COM, x along the SRB's heading (its body x axis
projected on the ground), z up: ``R_H = R_z(yaw)``, yaw = heading of the SRB body x axis
about world z. Vectors below are world vectors rotated by ``R_H^T``. F = 2 feet [left,
right].

===== ======================================= ====== ===== ===================================
index name                                    unit   frame from
===== ======================================= ====== ===== ===================================
0     COM height above the terrain under it   m      world z - h(x, y)
1-4   SRB orientation relative to H (x,y,z,w) \\-     H     R_H^T R as a unit quaternion, w >= 0
5-7   COM linear velocity                     m/s    H
8-10  SRB angular velocity                    rad/s  H
11-13 left foot position relative to the COM  m      H     eq. 2 (filtered f), z on the terrain
14-15 left foot velocity (x, y)               m/s    H     eq. 2
16    left foot heading relative to yaw       rad    H     eq. 3, wrapped to [-pi, pi)
17-22 right foot, as 11-16
23-24 cos psi, sin psi                        \\-           phase (supplement section 2)
25-26 cos, sin of the target heading          \\-     H     reference SRB heading - yaw
27-30 terrain height ahead                    m      H     h at x = 0.5, 1, 1.5, 2 m ahead,
                                                           minus h under the COM
===== ======================================= ====== ===== ===================================

Entries 0-26 are the 27-D layout of the authors' code. They add the 4 height samples only
for terrain variants; here they are always present (zero on flat ground) so that a policy
trained on flat ground can be evaluated on terrain with the same input size.
"""

from __future__ import annotations

import math

import numpy as np

from srb_env.sim.rigid_body import RigidBodyState
from srb_env.sim.terrain import Terrain
from srb_env.spatial import so3_log_one, wrap_angle

#: Distances ahead of the COM, along the heading, of the terrain height samples (m).
AHEAD_DISTANCES_M = (0.5, 1.0, 1.5, 2.0)

#: Names of the observation entries, in order.
OBS_NAMES = (
    "com_height",
    "orientation_qx",
    "orientation_qy",
    "orientation_qz",
    "orientation_qw",
    "linear_velocity_x",
    "linear_velocity_y",
    "linear_velocity_z",
    "angular_velocity_x",
    "angular_velocity_y",
    "angular_velocity_z",
    *(
        f"{foot}_{name}"
        for foot in ("left_foot", "right_foot")
        for name in ("x", "y", "z", "vx", "vy", "yaw")
    ),
    "phase_cos",
    "phase_sin",
    "target_heading_cos",
    "target_heading_sin",
    *(f"terrain_ahead_{d:g}m" for d in AHEAD_DISTANCES_M),
)
#: Size of the observation vector.
OBS_DIM = len(OBS_NAMES)


def heading_of(rotation: np.ndarray) -> float:
    """Heading (rad about world z) of the body x axis of a (3, 3) rotation."""
    return math.atan2(rotation[1, 0], rotation[0, 0])


def quat_xyzw_one(rot: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w), w >= 0, of one (3, 3) rotation (via its log)."""
    phi = so3_log_one(rot)
    angle = float(np.linalg.norm(phi))
    out = np.empty(4)
    out[:3] = phi * (0.5 if angle < 1e-12 else math.sin(0.5 * angle) / angle)
    out[3] = math.cos(0.5 * angle)
    return out


def observation(
    state: RigidBodyState,
    terrain: Terrain,
    foot_xy_m: np.ndarray,
    foot_vel_mps: np.ndarray,
    foot_yaw_rad: np.ndarray,
    phase_rad: float,
    ref_yaw_rad: float,
) -> np.ndarray:
    """The (OBS_DIM,) float32 observation; see the module docstring for the layout.

    Args:
        state: simulated SRB state.
        terrain: the ground.
        foot_xy_m: (F, 2) filtered foot positions, world frame (m).
        foot_vel_mps: (F, 2) their velocities, world frame (m/s).
        foot_yaw_rad: (F,) foot headings (rad).
        phase_rad: phase psi (rad).
        ref_yaw_rad: heading of the reference SRB at psi (rad).
    """
    yaw = heading_of(state.rotation)
    c, s = math.cos(yaw), math.sin(yaw)
    to_heading = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # R_H^T
    com = state.position_m
    query = np.empty((3 + len(AHEAD_DISTANCES_M), 2))
    query[0] = com[:2]
    query[1:3] = foot_xy_m
    query[3:] = com[:2] + np.outer(AHEAD_DISTANCES_M, (c, s))
    heights = terrain.height_m(query)
    ground = heights[0]
    out = np.empty(OBS_DIM)
    out[0] = com[2] - ground
    out[1:5] = quat_xyzw_one(to_heading @ state.rotation)
    out[5:8] = to_heading @ state.linear_velocity_mps
    out[8:11] = to_heading @ state.angular_velocity_radps
    feet = out[11:23].reshape(2, 6)  # per foot: x, y, z, vx, vy, yaw
    feet[:, :2] = (foot_xy_m - com[:2]) @ to_heading[:2, :2].T
    feet[:, 2] = heights[1:3] - com[2]
    feet[:, 3:5] = foot_vel_mps @ to_heading[:2, :2].T
    feet[:, 5] = wrap_angle(foot_yaw_rad - yaw)
    out[23], out[24] = math.cos(phase_rad), math.sin(phase_rad)
    out[25], out[26] = math.cos(ref_yaw_rad - yaw), math.sin(ref_yaw_rad - yaw)
    out[27:] = heights[3:] - ground
    return out.astype(np.float32)
