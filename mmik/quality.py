"""Quality of a full-body motion, scored the same way for MMIK's output and for the clip.

``motion_quality`` takes poses q (N, nq) at frame time dt, the stance flags and the SRB
velocity they should match; ``quality_report`` feeds it a retargeted result (and adds
the solver's figures), ``clip_quality`` the reference clip played back on the same
frame grid (the floor real mocap gives; ``mmik quality --reference CLIP``).

Every difference is time-aligned: a velocity at frame t is the central difference on
the configuration's Lie group, v_t = (difference(q_t, q_t+1) - difference(q_t, q_t-1))
/ (2 dt), in the tangent at q_t, and is compared with quantities at frame t (a backward
difference would lag by half a frame: 0.1-0.4 m/s at 30 fps on the clips).

* centroidal velocity error: |I_f^-1 J_m v_t - v| (linear, m/s; and angular, rad/s)
  against the SRB's velocity and, where given, against MMIK's own target (SRB velocity
  plus Ad_{R_y} Delta v, eq. 8-9).
* jerk: the motion resampled at ``JERK_RATE_HZ`` (``pin.interpolate``), so motions at
  different frame rates are measured on one grid; third differences per unit time.
  Joint jerk (rad/s^3): RMS over frames and every rotational coordinate, the root's
  orientation included; root jerk (m/s^3): RMS of the root position's third difference.
* ground penetration: the depth below the terrain of every collision shape's lowest
  points (``mmik.body_shapes``), all bodies, all frames.
* stance sliding: horizontal speed (central difference) of every contact point of a
  foot in stance at t - 1, t and t + 1; mean, median and 95th percentile.
* hyperextension: frames with a knee or elbow past straight (``mmik.limits``).
* solver: frames that did not converge, iterations.
* push response: for each push (a run of frames with a force), the pushed body point's
  displacement relative to the COM over the push, along the force; the share of pushes
  where it is positive.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from mmik.body_shapes import Shape, body_shapes, lowest_points
from mmik.centroidal import centroidal_velocity
from mmik.frames import contact_point_positions
from mmik.ground import GroundFn, ground_height_fn
from mmik.limits import JointLimits, hyperextended_frames, limits_from_clip
from mmik.retarget import RetargetResult
from srb_env.character import Character
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB, sample_reference

#: Common grid of the jerk figures, Hz.
JERK_RATE_HZ = 30.0


def central_velocities(model: pin.Model, q: np.ndarray, dt_s: float) -> np.ndarray:
    """(N - 2, nv) v_t at frames 1..N-2, the central difference in the tangent at q_t."""
    out = np.empty((len(q) - 2, model.nv))
    for t in range(1, len(q) - 1):
        ahead = pin.difference(model, q[t], q[t + 1])
        behind = pin.difference(model, q[t], q[t - 1])
        out[t - 1] = (ahead - behind) / (2.0 * dt_s)
    return out


def resample_poses(model: pin.Model, q: np.ndarray, dt_s: float, rate_hz: float) -> np.ndarray:
    """Poses ``q`` (N, nq) at frame time ``dt_s`` resampled every 1 / ``rate_hz`` s."""
    step = 1.0 / rate_hz
    if abs(step - dt_s) < 1e-9:
        return q
    times = np.arange(int(np.floor((len(q) - 1) * dt_s / step + 1e-9)) + 1) * step
    u = times / dt_s
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), len(q) - 2)
    w = np.clip(u - i0, 0.0, 1.0)
    return np.array(
        [pin.interpolate(model, q[i], q[i + 1], float(a)) for i, a in zip(i0, w, strict=True)]
    )


def jerk_rms(model: pin.Model, q: np.ndarray, dt_s: float) -> tuple[float, float]:
    """(joint jerk RMS rad/s^3, root jerk RMS m/s^3) on the ``JERK_RATE_HZ`` grid."""
    grid = resample_poses(model, q, dt_s, JERK_RATE_HZ)
    h = 1.0 / JERK_RATE_HZ
    if len(grid) < 4:
        return float("nan"), float("nan")
    vel = np.array([pin.difference(model, a, b) / h for a, b in itertools.pairwise(grid)])
    rotational = np.ones(model.nv, dtype=bool)
    rotational[:3] = False  # the root's translation, in m: measured in the world below
    joint = np.diff(vel[:, rotational], n=2, axis=0) / h**2
    root = np.diff(grid[:, :3], n=3, axis=0) / h**3
    return float(np.sqrt((joint**2).mean())), float(np.sqrt((root**2).sum(axis=1).mean()))


def penetration_depths_m(
    model: pin.Model, shapes: tuple[Shape, ...], q: np.ndarray, ground: GroundFn
) -> np.ndarray:
    """(N,) deepest penetration (m, >= 0) of any shape below the ground per frame."""
    data = model.createData()
    out = np.empty(len(q))
    for t, x in enumerate(q):
        pin.forwardKinematics(model, data, x)
        points = lowest_points(shapes, data)
        out[t] = max(float(np.max(ground(points[:, :2]) - points[:, 2])), 0.0)
    return out


def stance_sliding_mps(points_m: np.ndarray, stance: np.ndarray, dt_s: float) -> np.ndarray:
    """Horizontal speeds (m/s) of contact points ``points_m`` (N, F, K, 3) of feet in stance
    (``stance`` (N, F)) at t - 1, t and t + 1, by central difference; flat array."""
    speed = np.linalg.norm(points_m[2:, ..., :2] - points_m[:-2, ..., :2], axis=-1) / (2 * dt_s)
    held = stance[2:] & stance[1:-1] & stance[:-2]
    return speed[np.broadcast_to(held[..., None], speed.shape)]


def push_response(
    model: pin.Model, q: np.ndarray, force_n: np.ndarray, point_m: np.ndarray
) -> tuple[int, int]:
    """(pushes, pushes whose pushed point moved along the force relative to the COM).

    A push is a run of frames with a non-zero force; its point is the body frame
    nearest the point of application at the run's first frame.
    """
    data = model.createData()
    active = np.linalg.norm(force_n, axis=1) > 0.0
    starts = np.flatnonzero(active & ~np.r_[False, active[:-1]])
    along = 0
    for s in starts:
        e = s
        while e + 1 < len(q) and active[e + 1]:
            e += 1
        pin.framesForwardKinematics(model, data, q[s])
        frame = int(np.argmin([np.linalg.norm(f.translation - point_m[s]) for f in data.oMf[1:]]))
        rel = []
        for t in (max(s - 1, 0), e):
            pin.framesForwardKinematics(model, data, q[t])
            com = pin.centerOfMass(model, data, q[t])
            rel.append(data.oMf[frame + 1].translation - com)
        along += int((rel[1] - rel[0]) @ force_n[s] > 0.0)
    return len(starts), along


def _figure(
    report: dict[str, Any],
    name: str,
    values: np.ndarray,
    f: Callable[[np.ndarray], Any],
    scale: float = 1.0,
) -> None:
    """``report[name] = scale * f(values)``; an error naming the figure when there is
    nothing to measure (a NaN in a report reads as a figure)."""
    if not values.size:
        raise ValueError(f"quality figure {name}: nothing to measure (no frame qualifies)")
    report[name] = scale * float(f(values))


def motion_quality(
    character: Character,
    q: np.ndarray,
    dt_s: float,
    stance: np.ndarray,
    srb_velocity: np.ndarray,
    ground: GroundFn,
    limits: JointLimits,
    target_velocity: np.ndarray | None = None,
) -> dict[str, float]:
    """The figures of the module docstring for poses ``q`` (N, nq) at frame time ``dt_s``.

    Args:
        stance: (N, F) feet in stance.
        srb_velocity: (N, 6) [m/s, rad/s] the SRB's velocity per frame, world.
        ground: the terrain's height.
        limits: the character's joint limits (hyperextension).
        target_velocity: (N, 6) MMIK's centroidal velocity target, or None.

    Raises:
        ValueError: fewer than 4 frames, or shapes that do not match ``q``.
    """
    model = character.model
    n = len(q)
    if n < 4:
        raise ValueError(f"quality needs at least 4 frames, got {n}")
    if stance.shape[0] != n or srb_velocity.shape != (n, 6):
        raise ValueError(
            f"stance {stance.shape} and srb_velocity {srb_velocity.shape} must have {n} rows"
        )
    data = model.createData()
    vel = central_velocities(model, q, dt_s)
    cv = np.array(
        [centroidal_velocity(model, data, x, v) for x, v in zip(q[1:-1], vel, strict=True)]
    )
    report: dict[str, float] = {}
    targets = {"srb": srb_velocity}
    if target_velocity is not None:
        targets["target"] = target_velocity
    for name, want in targets.items():
        lin = np.linalg.norm(cv[:, :3] - want[1:-1, :3], axis=1)
        ang = np.linalg.norm(cv[:, 3:] - want[1:-1, 3:], axis=1)
        _figure(report, f"centroidal_vel_error_vs_{name}_mean_mps", lin, np.mean)
        _figure(report, f"centroidal_vel_error_vs_{name}_max_mps", lin, np.max)
        _figure(report, f"angular_vel_error_vs_{name}_mean_radps", ang, np.mean)
    joint_jerk, root_jerk = jerk_rms(model, q, dt_s)
    report["joint_jerk_rms_radps3"] = joint_jerk
    report["root_jerk_rms_mps3"] = root_jerk
    depth = penetration_depths_m(model, body_shapes(character), q, ground)
    _figure(report, "penetration_max_cm", depth, np.max, 100.0)
    report["penetration_frames"] = int((depth > 0.0).sum())
    slide = stance_sliding_mps(contact_point_positions(character, q), stance, dt_s)
    _figure(report, "stance_sliding_mean_cmps", slide, np.mean, 100.0)
    _figure(report, "stance_sliding_median_cmps", slide, np.median, 100.0)
    _figure(report, "stance_sliding_p95_cmps", slide, lambda v: np.percentile(v, 95), 100.0)
    report["hyperextended_frames"] = int(hyperextended_frames(limits, q).sum())
    report["frames"] = n
    return report


def quality_report(
    result: RetargetResult, character: Character, limits: JointLimits | None = None
) -> dict[str, float]:
    """``motion_quality`` of a retargeted motion, plus the solver's and the pushes' figures.

    ``limits`` default to the solver's (``result.limits``).
    """
    roll = result.rollout
    velocity = np.concatenate([roll.lin_vel_mps, roll.ang_vel_radps], axis=1)
    report = motion_quality(
        character,
        result.q,
        result.dt_s,
        roll.contact,
        velocity,
        ground_height_fn(roll.terrain_config),
        limits or result.limits,
        result.targets.centroidal_vel,
    )
    target_err = np.linalg.norm(
        contact_point_positions(character, result.q) - result.targets.contact_points_m, axis=-1
    )
    report["contact_target_error_mean_cm"] = 100 * float(target_err.mean())
    report["contact_target_error_max_cm"] = 100 * float(target_err.max())
    # Over every stance frame of every foot (not only points judged planted).
    stance_err = target_err[roll.contact]
    _figure(report, "contact_target_error_stance_mean_cm", stance_err, np.mean, 100.0)
    report["unconverged_frames"] = int((~result.converged).sum())
    report["iterations_mean"] = float(result.iterations.mean())
    report["iterations_max"] = int(result.iterations.max())
    pushes, along = push_response(character.model, result.q, roll.push_force_n, roll.push_point_m)
    report["pushes"] = pushes
    report["pushes_along_force"] = along
    span = roll.time_s[-1] - roll.time_s[0]
    # the clip's pace in this rollout (eq. 5's phase rate): the floor to compare with
    report["reference_rate"] = float((roll.reference_time_s[-1] - roll.reference_time_s[0]) / span)
    return report


def clip_quality(
    motion: Motion, ref: ReferenceSRB, duration_s: float, dt_s: float, rate: float = 1.0
) -> dict[str, float]:
    """``motion_quality`` of the clip itself (the floor): the full-body reference played
    for ``duration_s`` at frame time ``dt_s`` on flat ground, its stance flags and
    velocity from the reference SRB.

    ``rate`` plays the clip faster (reference time = rate x time), as a policy does
    through eq. 5's phase rate: velocities scale by the rate, jerk by its cube, so a
    policy at 1.7x the clip's pace is compared with the clip at that pace too.

    Raises:
        ValueError: a rate that is not positive.
    """
    from mmik.fullbody_reference import FullBodyReference

    if not (np.isfinite(rate) and rate > 0):
        raise ValueError(f"rate must be > 0, got {rate}")
    time_s = np.arange(int(np.floor(duration_s / dt_s + 1e-9)) + 1) * dt_s
    tau = rate * time_s
    q = FullBodyReference(motion, ref).poses(tau)
    s = sample_reference(ref, tau)
    velocity = rate * np.concatenate([s.com_vel_mps, s.ang_vel_radps], axis=1)
    limits = limits_from_clip(motion.character.model, motion.q)
    return motion_quality(
        motion.character, q, dt_s, s.contact, velocity, ground_height_fn(None), limits
    )
