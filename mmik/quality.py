"""Quality of a retargeted motion against its SRB rollout (the figures of docs/mmik.md).

All per-frame quantities come from the output poses with pinocchio; velocities are
backward differences over the output frame time.

* contact error during stance: distance from each *planted* contact point of a stance
  foot to the SRB's contact point (planted: the target is the SRB's point, i.e. the
  delta keeps the point on the ground; a heel rising before toe-off is not planted).
* foot sliding during stance: horizontal speed of planted points on consecutive
  planted frames.
* ground penetration: depth of any contact point below the ground, all frames.
* centroidal-velocity error: |I_f^-1 J_m x_dot - v_t| against the SRB's own velocity
  (linear, and angular separately), frames 1..N-1.
* joint jerk: third backward difference of the joint coordinates (root excluded),
  RMS over coordinates, averaged over frames.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from mmik.centroidal import centroidal_velocity
from mmik.retarget import RetargetResult
from srb_env.character import Character
from srb_env.terrain import make_terrain

#: Ground-height functions for terrain configs simple enough to evaluate here.
GroundFn = Callable[[np.ndarray], np.ndarray]


def ground_height_fn(terrain: dict[str, Any] | None) -> GroundFn:
    """z = h(x, y) of the rollout's terrain (its ``Terrain.config()``; None: flat at z = 0).

    ``xy`` is (..., 2) in m; the result (...) in m.
    """
    if terrain is None:
        return lambda xy: np.zeros(np.shape(xy)[:-1])
    params = dict(terrain)
    return make_terrain(params.pop("kind"), **params).height_m


def contact_point_positions(character: Character, q: np.ndarray) -> np.ndarray:
    """(N, F, K, 3) world positions of the contact frames for poses ``q`` (N, nq)."""
    model = character.model
    data = model.createData()
    ids = character.contact_frame_ids()
    out = np.empty((len(q), *ids.shape, 3))
    for t, x in enumerate(q):
        pin.framesForwardKinematics(model, data, x)
        for (j, k), fid in np.ndenumerate(ids):
            out[t, j, k] = data.oMf[int(fid)].translation
    return out


def quality_report(result: RetargetResult, character: Character) -> dict[str, float]:
    """The figures listed in the module docstring, as a flat dict (units in the keys)."""
    model, data = character.model, character.model.createData()
    roll, dt, q = result.rollout, result.dt_s, result.q
    points = contact_point_positions(character, q)
    planted = roll.contact[:, :, None] & (
        np.linalg.norm(result.targets.contact_points_m - roll.contact_points_m, axis=-1) < 1e-6
    )
    error = np.linalg.norm(points - roll.contact_points_m, axis=-1)[planted]
    both = planted[1:] & planted[:-1]
    slide = np.linalg.norm(np.diff(points[..., :2], axis=0), axis=-1)[both] / dt
    ground = ground_height_fn(roll.terrain_config)
    depth = np.maximum(ground(points[..., :2]) - points[..., 2], 0.0)
    vel = np.array([pin.difference(model, a, b) / dt for a, b in zip(q[:-1], q[1:], strict=True)])
    cv = np.array([centroidal_velocity(model, data, x, v) for x, v in zip(q[1:], vel, strict=True)])
    lin_err = np.linalg.norm(cv[:, :3] - roll.lin_vel_mps[1:], axis=1)
    ang_err = np.linalg.norm(cv[:, 3:] - roll.ang_vel_radps[1:], axis=1)
    jerk = np.diff(vel[:, 6:], n=2, axis=0) / dt**2
    jerk_rms = np.sqrt((jerk**2).mean(axis=1)) if len(jerk) else np.array([np.nan])

    def stat(values: np.ndarray, f: Callable[[np.ndarray], float]) -> float:
        return float(f(values)) if values.size else float("nan")

    return {
        "contact_error_mean_cm": 100 * stat(error, np.mean),
        "contact_error_max_cm": 100 * stat(error, np.max),
        "foot_sliding_mean_cmps": 100 * stat(slide, np.mean),
        "foot_sliding_max_cmps": 100 * stat(slide, np.max),
        "penetration_max_cm": 100 * stat(depth, np.max),
        "centroidal_vel_error_mean_mps": stat(lin_err, np.mean),
        "centroidal_vel_error_max_mps": stat(lin_err, np.max),
        "angular_vel_error_mean_radps": stat(ang_err, np.mean),
        "joint_jerk_rms_radps3": stat(jerk_rms, np.mean),
    }
