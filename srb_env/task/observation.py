"""The observation vector, in the simulated SRB's heading frame.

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
25-26 cos, sin of the target heading          \\-     H     target heading - yaw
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

from srb_env.compiled import inner_kernel
from srb_env.sim.feet import FeetState
from srb_env.sim.rigid_body import StateRecord
from srb_env.spatial import heading_rad, mat3_mul, so3_log_one, wrap_angle_one
from srb_env.terrain import Surface, surface_query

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


_AHEAD_M = np.array(AHEAD_DISTANCES_M)


@inner_kernel
def quat_xyzw_one(rot: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (x, y, z, w), w >= 0, of one (3, 3) rotation (via its log)."""
    phi = so3_log_one(rot)
    angle = math.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    scale = 0.5 if angle < 1e-12 else math.sin(0.5 * angle) / angle
    out = np.empty(4)
    for i in range(3):  # (element loops compile faster than array expressions)
        out[i] = phi[i] * scale
    out[3] = math.cos(0.5 * angle)
    return out


@inner_kernel
def height_queries(
    position_m: np.ndarray, rotation: np.ndarray, foot_xy_m: np.ndarray, ahead_m: np.ndarray
) -> np.ndarray:
    """(1 + F + A, 2) the world (x, y) where the observation reads the terrain height:
    under the COM, under each foot, and at the distances ``ahead_m`` (A,) along the heading."""
    yaw = heading_rad(rotation)
    c, s = math.cos(yaw), math.sin(yaw)
    n_feet = foot_xy_m.shape[0]
    out = np.empty((1 + n_feet + len(ahead_m), 2))
    out[0, 0], out[0, 1] = position_m[0], position_m[1]
    for j in range(n_feet):  # (element loops compile faster than slices)
        out[1 + j, 0], out[1 + j, 1] = foot_xy_m[j, 0], foot_xy_m[j, 1]
    for k in range(len(ahead_m)):
        out[1 + n_feet + k, 0] = position_m[0] + ahead_m[k] * c
        out[1 + n_feet + k, 1] = position_m[1] + ahead_m[k] * s
    return out


@inner_kernel
def observation_vector(
    body: StateRecord,
    feet: FeetState,
    phase_rad: float,
    target_heading_rad: float,
    surface: Surface,
) -> np.ndarray:
    """The (OBS_DIM,) float32 observation of the module docstring; the terrain is read at
    :func:`height_queries`.

    Args:
        body: the SRB state.
        feet: the filtered feet (positions, velocities, headings).
        phase_rad: psi (rad).
        target_heading_rad: the heading the character should face (rad about world z).
        surface: the terrain.
    """
    position_m, rotation = body.position_m, body.rotation
    foot_xy_m = feet.particles[:, :2, 0]
    foot_vel_mps = feet.particles[:, :2, 1]
    query = height_queries(position_m, rotation, foot_xy_m, _AHEAD_M)
    heights_m, _ = surface_query(surface, query)
    yaw = heading_rad(rotation)
    c, s = math.cos(yaw), math.sin(yaw)
    to_heading = np.zeros((3, 3))  # R_H^T
    to_heading[0, 0], to_heading[0, 1] = c, s
    to_heading[1, 0], to_heading[1, 1] = -s, c
    to_heading[2, 2] = 1.0
    ground = heights_m[0]
    out = np.empty(OBS_DIM)
    out[0] = position_m[2] - ground
    quat = quat_xyzw_one(mat3_mul(to_heading, rotation))
    for i in range(4):  # (element loops compile faster than slices)
        out[1 + i] = quat[i]
    v, w = body.linear_velocity_mps, body.angular_velocity_radps
    out[5], out[6], out[7] = c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]
    out[8], out[9], out[10] = c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2]
    n_feet = foot_xy_m.shape[0]
    for j in range(n_feet):  # per foot: x, y, z, vx, vy, yaw
        dx, dy = foot_xy_m[j, 0] - position_m[0], foot_xy_m[j, 1] - position_m[1]
        vx, vy = foot_vel_mps[j, 0], foot_vel_mps[j, 1]
        k = 11 + 6 * j
        out[k], out[k + 1] = c * dx + s * dy, -s * dx + c * dy
        out[k + 2] = heights_m[1 + j] - position_m[2]
        out[k + 3], out[k + 4] = c * vx + s * vy, -s * vx + c * vy
        out[k + 5] = wrap_angle_one(feet.particles[j, 2, 0] - yaw)
    k = 11 + 6 * n_feet
    out[k], out[k + 1] = math.cos(phase_rad), math.sin(phase_rad)
    out[k + 2] = math.cos(target_heading_rad - yaw)
    out[k + 3] = math.sin(target_heading_rad - yaw)
    for i in range(len(_AHEAD_M)):
        out[k + 4 + i] = heights_m[1 + n_feet + i] - ground
    return out.astype(np.float32)
