"""MMIK one frame at a time, as an SRB runs: eq. 9 per frame, warm-started.

:func:`mmik.retarget.retarget` works on a whole rollout and reads the future (a swing
foot's target goes from where it lifted off to where it lands next). A live character
has no future, so :class:`StreamingRetargeter` takes one SRB state at a time (any object
with the rollout's per-step fields: the env's ``Snapshot``, or a row of a ``Rollout``)
and returns the pose for it. Every target is the batch one (``mmik.targets``: x_bar
aligned by the COM-frame delta, its backward-difference velocity, the centroidal
velocity with its delta, the push), but for a swing foot's, which cannot know the
landing spot ahead:

* a swing foot goes from its last stance target to the SRB's swing-foot points (the
  SRB's swing foot is placed at its landing target from lift-off on) by the share of
  the reference's own swing time that has passed (reference time from the lift-off to
  the reference foot's next touch-down), and rises as the reference foot rises over
  its height at the lift-off.

A state may blend two controllers (a live transition, ``trainers.blended_policy``): the
caller gives its :data:`Mix` (the controllers A and B in force, the weight of B and each
clip's own time, as ``BlendedController.state()`` and a format-4 rollout's
``controller``, ``blend_weight``, ``clip_time_s``) and the clips of the controllers
(:meth:`StreamingRetargeter.add_clip`). x_bar and Delta v are then those of the batch
retarget of such a rollout (``mmik.targets.clip_poses``, ``blend_poses``): A's and B's,
each aligned on the SRB with its own deltas, blended with the weight; the joint limits
span every clip's. A swing is timed by the clip of the controller with the larger weight
at its lift-off, read at that clip's own time; when that controller leaves the mix (the
blend hands over, or a new one starts), the swing goes on from where its target is,
timed by the clip then in force. A switch of controllers from one state to the next
(a blend of 0 s) fades x_bar and Delta v from the previous controller's (its clock run
on) to the new one's over ``SWITCH_FADE_S``, as the batch retarget does
(``mmik.targets.switch_fades``).

Poses are solved at the deltas' frame time ``deltas.dt_s`` (the caller feeds a state
every ``dt_s`` of simulated time).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pinocchio as pin

from mmik.deltas import Deltas
from mmik.fullbody_reference import FullBodyReference
from mmik.ground import ground_height_fn
from mmik.limits import limits_from_clip
from mmik.retarget import solve_frame
from mmik.solver import FrameTargets, MMIKSolver, MMIKWeights, SolverParams
from mmik.targets import (
    SWITCH_FADE_S,
    ClipTargets,
    blend_poses,
    clip_poses,
    fade_from,
    stance_points,
    switch_fade_at,
)
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB
from srb_env.sim.reference_clock import ReferenceClock
from srb_env.spatial import yaw_matrix, yaw_of

#: The controllers in force for one state: ((A, B) clip indices, the weight of B in
#: [0, 1], (A's, B's) own clip times (s)); ((i, i), 0, (tau, tau)) for one alone.
Mix = tuple[tuple[int, int], float, tuple[float, float]]


class SrbState(Protocol):
    """One SRB state (world frame, SI units; F feet, K contact points per foot)."""

    reference_time_s: float
    phase_rad: float
    com_pos_m: np.ndarray  # (3,)
    rot: np.ndarray  # (3, 3)
    lin_vel_mps: np.ndarray  # (3,)
    ang_vel_radps: np.ndarray  # (3,)
    contact: np.ndarray  # (F,) stance flags
    contact_points_m: np.ndarray  # (F, K, 3)
    foot_yaw_rad: np.ndarray  # (F,)
    push_force_n: np.ndarray  # (3,)
    push_point_m: np.ndarray  # (3,)


class _Swing:
    """A swing under way: its start targets, the reference foot then, the clip it is
    timed by (an index of the retargeter's clips), its time span on that clip and its
    last target."""

    def __init__(
        self, start_m: np.ndarray, ref_lift_m: np.ndarray, clip: int, tau_s: float, td_s: float
    ):
        self.start_m, self.ref_lift_m, self.last_m = start_m, ref_lift_m, start_m
        self.clip, self.tau_s, self.touchdown_s = clip, tau_s, td_s

    def share(self, tau_s: float) -> float:
        """Share of the reference's swing time passed at reference time ``tau_s`` (0-1)."""
        span = self.touchdown_s - self.tau_s
        if not (np.isfinite(span) and span > 0):
            return 1.0
        return float(np.clip((tau_s - self.tau_s) / span, 0.0, 1.0))


def _clip_time(mix: Mix, clip: int) -> float | None:
    """Clip ``clip``'s own time in ``mix``, None when it is not in force."""
    (a, b), _, (time_a, time_b) = mix
    if clip == b:
        return float(time_b)
    return float(time_a) if clip == a else None


def _leading(mix: Mix) -> tuple[int, float]:
    """The clip with the larger weight in ``mix`` and its own time."""
    (a, b), weight, (time_a, time_b) = mix
    return (b, float(time_b)) if weight >= 0.5 else (a, float(time_a))


class StreamingRetargeter:
    """Full-body poses for SRB states fed one at a time (module docstring).

    Args:
        motion: the clip; ``ref`` its reference SRB; ``deltas`` its eq. 6-8 deltas (clip 0;
            more with :meth:`add_clip`).
        terrain: the terrain's ``config()`` (the sole term), or None for z = 0.
        weights, params: solver settings (``mmik.solver`` defaults).

    State: the last solution and x_bar, each foot's last stance target and swing.
    """

    def __init__(
        self,
        motion: Motion,
        ref: ReferenceSRB,
        deltas: Deltas,
        terrain: dict | None = None,
        weights: MMIKWeights | None = None,
        params: SolverParams | None = None,
    ):
        self.character = motion.character
        self.model = motion.character.model
        self._data = self.model.createData()
        self._contact_ids = self.character.contact_frame_ids()
        self._solver_settings = (ground_height_fn(terrain), weights, params)
        self.clips: list[ClipTargets] = []
        self._clocks: list[ReferenceClock] = []
        self._frames: list[np.ndarray] = []
        self.dt_s = deltas.dt_s
        self.add_clip(motion, ref, deltas)
        self.reset()

    @property
    def ref(self) -> ReferenceSRB:
        """Clip 0's reference SRB."""
        return self.clips[0].ref

    @property
    def deltas(self) -> Deltas:
        """Clip 0's deltas."""
        return self.clips[0].deltas

    def add_clip(self, motion: Motion, ref: ReferenceSRB, deltas: Deltas) -> int:
        """Another controller's clip (its index, as a :data:`Mix` names it); the joint
        limits then span every clip's.

        Raises:
            ValueError: deltas at another frame time than clip 0's, or another character.
        """
        if abs(deltas.dt_s - self.dt_s) > 1e-12 or motion.character.name != self.character.name:
            raise ValueError(
                f"clip {motion.name!r}: deltas at {deltas.dt_s} s on {motion.character.name!r}; "
                f"the stream runs at {self.dt_s} s on {self.character.name!r}"
            )
        self.clips.append(ClipTargets(FullBodyReference(motion, ref), ref, deltas))
        self._clocks.append(ReferenceClock(ref))
        self._frames.append(motion.q)
        limits = limits_from_clip(self.model, np.concatenate(self._frames))
        self.solver = MMIKSolver(self.character, limits, *self._solver_settings)
        return len(self.clips) - 1

    def reset(self) -> None:
        """Forget the past: the next state starts a new motion (after a jump in time or
        place, such as an env reset)."""
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._last_velocity: np.ndarray | None = None
        n_feet = self._contact_ids.shape[0]
        self._last_stance: list[np.ndarray | None] = [None] * n_feet
        self._swing: list[_Swing | None] = [None] * n_feet
        self._last_mix: Mix | None = None
        self._clip_rate = 1.0  # the clip time's rate of the controller acting alone
        self._fade: tuple[int, float, float, float] | None = None  # clip, tau, rate, elapsed

    def _switch_fade(self, mix: Mix) -> tuple[int, float, float] | None:
        """The clip, clip time and weight of the new controller's x_bar while ``mix``
        follows a switch within ``SWITCH_FADE_S`` (module docstring); None otherwise."""
        last, self._last_mix = self._last_mix, mix
        (a, b), _, (tau_a, _) = mix
        alone = a == b
        if last is None or not alone:
            self._fade = None
            return None
        (last_a, last_b), _, (last_tau, _) = last
        if last_a == last_b == a:
            self._clip_rate = (tau_a - last_tau) / self.dt_s
        elif last_a == last_b:  # switched from one step to the next
            self._fade = (last_a, last_tau, self._clip_rate, 0.0)
        else:  # a blend handed over
            self._fade = None
        if self._fade is None:
            return None
        clip, tau_s, rate, elapsed_s = self._fade
        elapsed_s += self.dt_s
        if elapsed_s >= SWITCH_FADE_S:
            self._fade = None
            return None
        self._fade = (clip, tau_s, rate, elapsed_s)
        tau_now, weight = switch_fade_at(tau_s, rate, elapsed_s, SWITCH_FADE_S)
        return clip, float(tau_now), float(weight)

    def _contact_points(self, q: np.ndarray) -> np.ndarray:
        """(F, K, 3) world contact-frame positions of pose ``q``."""
        pin.framesForwardKinematics(self.model, self._data, q)
        out = np.empty((*self._contact_ids.shape, 3))
        for (j, k), fid in np.ndenumerate(self._contact_ids):
            out[j, k] = self._data.oMf[int(fid)].translation
        return out

    def reference_pose(self, state: SrbState, mix: Mix) -> tuple[np.ndarray, np.ndarray]:
        """x_bar: each clip's reference pose at its time moved onto the SRB frame times
        its Delta T (eq. 6), blended with the weight; and Delta v (6,) likewise."""
        (a, b), weight, (time_a, time_b) = mix
        com, rot = np.asarray(state.com_pos_m)[None], np.asarray(state.rot)[None]
        side_a = clip_poses(self.clips[a], com, rot, np.array([time_a]))
        if weight > 0:
            side_b = clip_poses(self.clips[b], com, rot, np.array([time_b]))
            side_a = blend_poses(self.model, side_a, side_b, np.array([weight]))
        return side_a[0][0], side_a[1][0]

    def _swing_target(self, j: int, mix: Mix, ref_m: np.ndarray, srb_m: np.ndarray) -> np.ndarray:
        """Foot ``j``'s targets in swing (module docstring)."""
        swing = self._swing[j]
        tau = None if swing is None else _clip_time(mix, swing.clip)
        if tau is None:  # lift-off, a swing under way at the first state, or a new clip
            clip, tau = _leading(mix)
            if swing is None:
                start = ref_m if self._last_stance[j] is None else self._last_stance[j]
                lift = ref_m.copy()
            else:
                start, lift = swing.last_m, swing.ref_lift_m
            touchdown = float(self._clocks[clip].next_touchdowns_s(tau)[j])
            swing = self._swing[j] = _Swing(start, lift, clip, tau, touchdown)
        s = swing.share(tau)
        out = (1 - s) * swing.start_m + s * srb_m
        swing.last_m = out.copy()
        out[:, 2] += ref_m[:, 2] - swing.ref_lift_m[:, 2]
        return out

    def _foot_targets(self, state: SrbState, ref_points_m: np.ndarray, mix: Mix) -> np.ndarray:
        """(F, K, 3) contact targets: stance as in the batch, swing as the module says."""
        out = np.empty_like(ref_points_m)
        for j, in_stance in enumerate(np.asarray(state.contact, dtype=bool)):
            ref = ref_points_m[j]
            srb_points = np.asarray(state.contact_points_m[j], dtype=float)
            if not in_stance:
                out[j] = self._swing_target(j, mix, ref, srb_points)
                continue
            forward = ref[0] - ref[-1]
            turn = float(state.foot_yaw_rad[j]) - np.arctan2(forward[1], forward[0])
            turn = (turn + np.pi) % (2 * np.pi) - np.pi
            out[j] = stance_points(srb_points[None], ref[None], np.array([turn]))[0]
            self._last_stance[j], self._swing[j] = out[j], None
        return out

    def step(self, state: SrbState, mix: Mix | None = None) -> tuple[np.ndarray, bool]:
        """The pose (nq,) for ``state`` and whether its solve converged.

        Args:
            state: the SRB state.
            mix: the controllers in force (:data:`Mix`); None: clip 0 alone at the
                state's reference time.
        """
        if mix is None:
            tau = float(state.reference_time_s)
            mix = ((0, 0), 0.0, (tau, tau))
        pose, dv = self.reference_pose(state, mix)
        fade = self._switch_fade(mix)
        if fade is not None:
            clip, tau_s, weight = fade
            com, rot = np.asarray(state.com_pos_m)[None], np.asarray(state.rot)[None]
            faded = fade_from(
                self.model,
                self.clips[clip],
                com,
                rot,
                np.array([tau_s]),
                np.array([weight]),
                (pose[None], dv[None]),
            )
            pose, dv = faded[0][0], faded[1][0]
        if self._previous is None:
            pose_vel = np.zeros(self.model.nv)
        else:
            pose_vel = pin.difference(self.model, self._previous[1], pose) / self.dt_s
        heading = yaw_matrix(float(yaw_of(state.rot)))
        velocity = np.concatenate([state.lin_vel_mps, state.ang_vel_radps])
        velocity = velocity + (dv.reshape(2, 3) @ heading.T).ravel()  # Ad_{R_y} Delta v (eq. 8)
        # the backward difference meets the mean of the two frames' targets (mmik.targets)
        last = velocity if self._last_velocity is None else self._last_velocity
        self._last_velocity = velocity
        frame = FrameTargets(
            pose,
            pose_vel,
            self._foot_targets(state, self._contact_points(pose), mix),
            0.5 * (last + velocity),
            np.asarray(state.push_force_n, dtype=float),
            None,
            np.asarray(state.contact, dtype=bool),
        )
        x, _, converged = solve_frame(
            self.solver, frame, np.asarray(state.push_point_m), self._previous, self.dt_s
        )
        self._previous = (x, pose)
        return x, converged
