"""What MMIK's eq. 9 asks of each output frame, from the SRB rollout and the deltas.

Per frame t (phase psi_t, reference time tau_t):
* x_bar_t: the full-body reference at tau_t (cycle shift included, loop seam blended;
  ``FullBodyReference``) moved rigidly so that its COM frame T_check(tau_t) lands on
  the SRB frame times the COM-frame delta, T_t exp(Delta T(psi_t)) (eq. 6, 9); and
  x_bar_dot_t = difference(x_bar_{t-1}, x_bar_t) / dt (zero at t = 0).
* Contact targets (first term of eq. 9), from x_bar's own contact points X^k
  (``contact_targets``). Departure: the supplement carries Delta c (eq. 7) by the SRB
  foot frame F(F_t, f_t); but the SRB's swing foot frame snaps to its landing spot at
  lift-off (20-36 cm on the shipped walk), so F_t Delta c jumps there and the full
  body kicks; and a policy's stance feet stand up to 22 cm sideways of the clip's, so
  the delta's lifted points (the heel rising) jump sideways against the planted ones.
  Here a stance foot stands on the SRB's contact points, its points keeping the
  reference foot's shape about its lowest point (a heel rises about the planted toe);
  a swing foot goes from where it lifted off to where the SRB lands it, along the
  reference foot's progress over its own swing, plus the reference's deviation from
  that straight path (the lift). A swing under way at the first frame starts where
  x_bar has the foot (the env's reset puts the SRB's swing foot at its landing spot).
* Centroidal velocity target (third term): v_t + Ad_{R_y} Delta v(psi_t), at frame t;
  eq. 9's backward difference x_dot_t is a velocity over the step from t - 1 to t, so
  it is compared with the mean of the targets at t - 1 and t (time-aligned: against
  the target at t it lagged by half a frame, 0.1-0.4 m/s on the clips at 30 fps).
* The push (fourth term): the rollout's force and point of application.
* The hands (a term of our own, docs/objects.md): where the rollout has the hands on a
  box, the left and right wrist ``HAND_SPREAD_M`` to either side of the hands' point on
  the face, across the SRB's heading.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmik.deltas import Deltas
from mmik.frames import align_pose, contact_point_positions, srb_frame
from mmik.fullbody_reference import FullBodyReference
from srb_env.character import Character
from srb_env.objects.pushable_box import HAND_SPREAD_M
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.reference.blend import smoothstep
from srb_env.rollout_file import Rollout
from srb_env.spatial import yaw_matrix, yaw_of

#: Height scale (m) of the soft choice of a stance foot's lowest point (its pivot).
PIVOT_SOFTNESS_M = 0.01
#: Below this reference stride (m) a swing's progress is its share of the swing's time.
MIN_STRIDE_M = 0.05
#: A switch of controllers from one step to the next (a blend of 0 s) is cross-faded in
#: x_bar over this long (s): the SRB may change its gait at once, a full body cannot
#: change its pose in a frame (walk -> jump switched at a gait event: a pose jump that
#: put the full body's jerk at the switch at 3.7x the steady state's).
SWITCH_FADE_S = 0.4


@dataclass(frozen=True, eq=False)
class Targets:
    """Per-frame targets of eq. 9 for N output frames (module docstring).

    Attributes:
        pose: (N, nq) x_bar.
        pose_vel: (N, nv) x_bar_dot by backward difference (row 0 zero).
        contact_points_m: (N, F, K, 3) contact-point targets, world.
        centroidal_vel: (N, 6) [m/s, rad/s] world-frame centroidal velocity targets.
        step_centroidal_vel: (N, 6) the target over the step from t - 1 to t (the mean of
            the two frames'; row 0 frame 0's), what eq. 9's backward difference meets.
        push_force_n: (N, 3) external force (zero when none).
        push_point_m: (N, 3) its point of application.
        hand_points_m: (N, 2, 3) the left and right hand's targets on a box's face.
        hands_on_box: (N,) the hands push a box (the hand term is on).
    """

    pose: np.ndarray
    pose_vel: np.ndarray
    contact_points_m: np.ndarray
    centroidal_vel: np.ndarray
    step_centroidal_vel: np.ndarray
    push_force_n: np.ndarray
    push_point_m: np.ndarray
    hand_points_m: np.ndarray
    hands_on_box: np.ndarray


def hand_targets(roll: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2, 3) left and right hand targets and (N,) whether the hands are on a box: on
    the first box the hands touch at each step (module docstring)."""
    n = roll.num_steps
    if roll.hands_on_box.shape[1] == 0:
        return np.zeros((n, 2, 3)), np.zeros(n, bool)
    first = np.argmax(roll.hands_on_box, axis=1)
    centre = roll.hand_point_m[np.arange(n), first]
    heading = yaw_of(roll.rot)
    left = np.stack([-np.sin(heading), np.cos(heading), np.zeros(n)], axis=1)
    points = np.stack([centre + HAND_SPREAD_M * left, centre - HAND_SPREAD_M * left], axis=1)
    return points, roll.hands_on_box.any(axis=1)


def _runs(flags: np.ndarray) -> list[tuple[int, int, bool]]:
    """(start, stop, value) of the runs of equal values in ``flags`` (N,), stop exclusive."""
    edges = np.flatnonzero(np.diff(flags.astype(int))) + 1
    bounds = np.r_[0, edges, len(flags)]
    return [(int(a), int(b), bool(flags[a])) for a, b in itertools.pairwise(bounds)]


def stance_points(
    srb_points_m: np.ndarray, ref_points_m: np.ndarray, yaw_turn_rad: np.ndarray
) -> np.ndarray:
    """(N, K, 3) stance targets of one foot: on the SRB's points, in the reference's shape.

    Each point k is put at sum_l w_l (S_l + R (X_k - X_l)): S the SRB's contact points,
    X the reference foot's, R the turn about z from the reference foot's heading to the
    SRB foot's, and w a soft choice of the reference's lowest point (weights
    exp(-z_l / ``PIVOT_SOFTNESS_M``)). A flat reference foot puts every point on the
    SRB's; a rising heel rises about the planted toe.

    Args:
        srb_points_m: (N, K, 3) S; ref_points_m: (N, K, 3) X; yaw_turn_rad: (N,).
    """
    z = ref_points_m[..., 2]
    w = np.exp(-(z - z.min(axis=1, keepdims=True)) / PIVOT_SOFTNESS_M)
    w /= w.sum(axis=1, keepdims=True)
    turn = yaw_matrix(yaw_turn_rad)  # (N, 3, 3)
    rel = ref_points_m[:, :, None] - ref_points_m[:, None]  # (N, k, l, 3): X_k - X_l
    moved = srb_points_m[:, None] + np.einsum("nij,nklj->nkli", turn, rel)
    return np.einsum("nl,nkli->nki", w, moved)


def _foot_yaw(points_m: np.ndarray) -> np.ndarray:
    """(N,) heading of a foot from its toe (first) to its heel (last) points (N, K, 3)."""
    forward = points_m[:, 0] - points_m[:, -1]
    return np.arctan2(forward[:, 1], forward[:, 0])


def swing_points(
    start_m: np.ndarray, end_m: np.ndarray, ref_points_m: np.ndarray, time_share: np.ndarray
) -> np.ndarray:
    """(M, K, 3) targets of one foot over a swing of M frames, between two placements.

    The foot goes from ``start_m`` (K, 3) to ``end_m`` (K, 3) by the reference foot's
    progress s along its own swing (the projection of its mean point's travel on its
    stride, from ``ref_points_m`` (M + 2, K, 3): the frames before, during and after;
    ``time_share`` (M,) where the reference stride is below ``MIN_STRIDE_M``), and adds
    the reference's deviation from its own straight path: X(t) - lerp(X_0, X_end, s).
    """
    mean = ref_points_m.mean(axis=1)
    stride = mean[-1] - mean[0]
    length2 = float(stride[:2] @ stride[:2])
    if length2 > MIN_STRIDE_M**2:
        s = np.clip((mean[1:-1, :2] - mean[0, :2]) @ stride[:2] / length2, 0.0, 1.0)
        s = np.maximum.accumulate(s)  # the foot does not go back
    else:
        s = time_share
    s3 = s[:, None, None]
    straight = (1 - s3) * ref_points_m[0] + s3 * ref_points_m[-1]
    return (1 - s3) * start_m + s3 * end_m + (ref_points_m[1:-1] - straight)


def contact_targets(roll: Rollout, ref_points_m: np.ndarray) -> np.ndarray:
    """(N, F, K, 3) contact targets of eq. 9's first term (module docstring).

    Args:
        roll: the rollout at the output rate (contact flags, SRB contact points, feet).
        ref_points_m: (N, F, K, 3) x_bar's contact points, world.
    """
    n, feet = roll.contact.shape
    out = np.empty_like(ref_points_m)
    for j in range(feet):
        ref = ref_points_m[:, j]
        turn = roll.foot_yaw_rad[:, j] - _foot_yaw(ref)
        turn = (turn + np.pi) % (2 * np.pi) - np.pi
        stance = stance_points(roll.contact_points_m[:, j], ref, turn)
        for a, b, in_stance in _runs(roll.contact[:, j]):
            if in_stance:
                out[a:b, j] = stance[a:b]
                continue
            # a swing: from the last stance target (or, at the start, the reference
            # foot) to the next one (or, at the end, the reference foot)
            start = stance[a - 1] if a > 0 else ref[0]
            end = stance[b] if b < n else ref[n - 1]
            before, after = max(a - 1, 0), min(b, n - 1)
            frames = np.concatenate([ref[before : before + 1], ref[a:b], ref[after : after + 1]])
            share = (np.arange(a, b) - before + 1.0) / (after - before + 1.0)
            out[a:b, j] = swing_points(start, end, frames, share)
    return out


@dataclass(frozen=True, eq=False)
class ClipTargets:
    """One controller's clip as MMIK reads it: its full-body reference, its reference SRB
    and its deltas (a blended rollout has one per entry of ``meta["controllers"]``)."""

    reference: FullBodyReference
    ref: ReferenceSRB
    deltas: Deltas


def clip_poses(
    clip: ClipTargets, com_pos_m: np.ndarray, rot: np.ndarray, tau_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x_bar of M SRB states from ``clip`` at its own times, and its centroidal-velocity
    deltas (module docstring; eq. 6, 8, 9).

    Args:
        clip: the controller's clip.
        com_pos_m: (M, 3) SRB positions; ``rot`` (M, 3, 3) its orientations.
        tau_s: (M,) the clip's own reference times.

    Returns:
        (M, nq) poses and (M, 6) Delta v (heading frame).
    """
    tau = np.asarray(tau_s, dtype=float)
    delta = clip.deltas.at(clip.ref.phase(tau))
    ref_now = sample_reference(clip.ref, tau)
    q_ref = clip.reference.poses(tau)
    pose = np.empty_like(q_ref)
    for k in range(len(tau)):
        target = srb_frame(com_pos_m[k], rot[k]) * pin.exp6(delta.com_frame[k])
        pose[k] = align_pose(q_ref[k], srb_frame(ref_now.com_pos_m[k], ref_now.rot[k]), target)
    return pose, delta.centroidal_vel


def blend_poses(
    model: pin.Model,
    a: tuple[np.ndarray, np.ndarray],
    b: tuple[np.ndarray, np.ndarray],
    weight: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The x_bar and Delta v of two controllers' clips blended with the SRB's weight
    (0: ``a``'s exactly): poses interpolated on the configuration's group, Delta v
    linearly. ``a`` and ``b`` are (M, nq) poses and (M, 6) deltas, ``weight`` (M,)."""
    w = np.asarray(weight, dtype=float)
    pose = np.array(a[0], dtype=float)
    for k in np.flatnonzero(w > 0):
        pose[k] = pin.interpolate(model, a[0][k], b[0][k], float(w[k]))
    return pose, (1 - w)[:, None] * a[1] + w[:, None] * b[1]


def _side_poses(
    roll: Rollout, clips: list[ClipTargets], side: int, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """x_bar and Delta v at ``rows`` from the controllers on ``side`` (0: A, 1: B) of
    ``roll.controller``, each at its own clip time."""
    n_q = clips[0].reference.model.nq
    pose, dv = np.empty((len(rows), n_q)), np.empty((len(rows), 6))
    owners = roll.controller[rows, side]
    for index in np.unique(owners):
        mine = owners == index
        at = rows[mine]
        pose[mine], dv[mine] = clip_poses(
            clips[index], roll.com_pos_m[at], roll.rot[at], roll.clip_time_s[at, side]
        )
    return pose, dv


def switch_fades(
    roll: Rollout, fade_s: float
) -> list[tuple[np.ndarray, int, np.ndarray, np.ndarray]]:
    """Where ``roll`` switches controller A to B from one step to the next: the rows of
    the ``fade_s`` after the switch (up to the next change of controllers), A's index,
    A's clip time there (its clock run on at its last rate) and the weight of B's x_bar
    (a smoothstep from 0 at the last row under A to 1 ``fade_s`` later)."""
    acting, alone = roll.controller[:, 0], roll.controller[:, 0] == roll.controller[:, 1]
    fades = []
    for k in np.flatnonzero(alone[1:] & alone[:-1] & (acting[1:] != acting[:-1])) + 1:
        start_s = roll.time_s[k - 1]
        end = k
        while end < roll.num_steps and (roll.controller[end] == roll.controller[k]).all():
            end += 1
        rows = np.arange(k, end)[roll.time_s[k:end] < start_s + fade_s]
        tau_a = roll.clip_time_s[k - 1, 0]
        rate = 1.0
        if k >= 2 and acting[k - 2] == acting[k - 1]:
            rate = (tau_a - roll.clip_time_s[k - 2, 0]) / (start_s - roll.time_s[k - 2])
        if not len(rows):
            continue
        fades.append(
            (
                rows,
                int(acting[k - 1]),
                *switch_fade_at(tau_a, rate, roll.time_s[rows] - start_s, fade_s),
            )
        )
    return fades


def switch_fade_at(
    tau_s: float, rate: float, elapsed_s: np.ndarray | float, fade_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """``elapsed_s`` after a switch from a controller whose clip time was ``tau_s`` at its
    last step under it, advancing at ``rate``: that clock run on, and the weight of the
    new controller's x_bar (a smoothstep from 0 to 1 over ``fade_s``)."""
    return tau_s + rate * elapsed_s, smoothstep(np.asarray(elapsed_s) / fade_s)


def fade_from(
    model: pin.Model,
    clip: ClipTargets,
    com_pos_m: np.ndarray,
    rot: np.ndarray,
    tau_s: np.ndarray,
    weight: np.ndarray,
    after: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The x_bar and Delta v ``after`` (M, nq), (M, 6) a switch, faded in from those of
    the previous controller's ``clip`` at its times ``tau_s`` (M,) on the SRB states
    ``com_pos_m``, ``rot`` with the new one's ``weight`` (M,)."""
    return blend_poses(model, clip_poses(clip, com_pos_m, rot, tau_s), after, weight)


def rollout_targets(
    roll: Rollout,
    character: Character,
    clips: list[ClipTargets],
    switch_fade_s: float = SWITCH_FADE_S,
) -> Targets:
    """Targets for every step of ``roll`` (already at the output frame time of the deltas).

    ``clips`` holds one :class:`ClipTargets` per controller of ``meta["controllers"]``.
    Where a step blends controllers A and B with weight w, x_bar is the interpolation
    (on the configuration's group) of A's and B's x_bar, each aligned on the SRB with its
    own COM-frame delta, and Delta v is interpolated with the same w: the deltas of A and
    B blended with the weight of the SRB's blend. Where A switches to B from one step to
    the next, x_bar and Delta v fade from A's (its clock run on) to B's over
    ``switch_fade_s`` (``switch_fades``; 0: x_bar switches with the SRB).
    """
    model = character.model
    n, dt = roll.num_steps, clips[0].deltas.dt_s
    every = np.arange(n)
    pose, dv = _side_poses(roll, clips, 0, every)
    blended = np.flatnonzero(roll.blend_weight > 0)
    if len(blended):
        pose[blended], dv[blended] = blend_poses(
            model,
            (pose[blended], dv[blended]),
            _side_poses(roll, clips, 1, blended),
            roll.blend_weight[blended],
        )
    for rows, previous, tau_s, weight in switch_fades(roll, switch_fade_s):
        pose[rows], dv[rows] = fade_from(
            model,
            clips[previous],
            roll.com_pos_m[rows],
            roll.rot[rows],
            tau_s,
            weight,
            (pose[rows], dv[rows]),
        )
    pose_vel = np.zeros((n, model.nv))
    for t in range(1, n):
        pose_vel[t] = pin.difference(model, pose[t - 1], pose[t]) / dt
    heading = yaw_matrix(yaw_of(roll.rot))  # (N, 3, 3)
    velocity = np.concatenate([roll.lin_vel_mps, roll.ang_vel_radps], axis=1)
    velocity += np.einsum("nij,nsj->nsi", heading, dv.reshape(n, 2, 3)).reshape(n, 6)  # Ad_{R_y}
    hands, hands_on = hand_targets(roll)
    return Targets(
        pose=pose,
        pose_vel=pose_vel,
        contact_points_m=contact_targets(roll, contact_point_positions(character, pose)),
        centroidal_vel=velocity,
        step_centroidal_vel=np.concatenate([velocity[:1], 0.5 * (velocity[1:] + velocity[:-1])]),
        push_force_n=roll.push_force_n,
        push_point_m=roll.push_point_m,
        hand_points_m=hands,
        hands_on_box=hands_on,
    )
