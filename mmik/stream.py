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

Poses are solved at the deltas' frame time ``deltas.dt_s`` (the caller feeds a state
every ``dt_s`` of simulated time).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import pinocchio as pin

from mmik.deltas import Deltas
from mmik.frames import align_pose, srb_frame
from mmik.fullbody_reference import FullBodyReference
from mmik.ground import ground_height_fn
from mmik.limits import limits_from_clip
from mmik.retarget import solve_frame
from mmik.solver import FrameTargets, MMIKSolver, MMIKWeights, SolverParams
from mmik.targets import stance_points
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.sim.reference_clock import ReferenceClock
from srb_env.spatial import yaw_matrix, yaw_of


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
    """A swing under way: its start targets, the reference foot then, its time span."""

    def __init__(self, start_m: np.ndarray, ref_lift_m: np.ndarray, tau_s: float, td_s: float):
        self.start_m, self.ref_lift_m = start_m, ref_lift_m
        self.tau_s, self.touchdown_s = tau_s, td_s

    def share(self, tau_s: float) -> float:
        """Share of the reference's swing time passed at reference time ``tau_s`` (0-1)."""
        span = self.touchdown_s - self.tau_s
        if not (np.isfinite(span) and span > 0):
            return 1.0
        return float(np.clip((tau_s - self.tau_s) / span, 0.0, 1.0))


class StreamingRetargeter:
    """Full-body poses for SRB states fed one at a time (module docstring).

    Args:
        motion: the clip; ``ref`` its reference SRB; ``deltas`` its eq. 6-8 deltas.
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
        self.character, self.ref, self.deltas = motion.character, ref, deltas
        self.model = motion.character.model
        self._data = self.model.createData()
        self._contact_ids = self.character.contact_frame_ids()
        self._reference = FullBodyReference(motion, ref)
        self._clock = ReferenceClock(ref)
        limits = limits_from_clip(self.model, motion.q)
        self.solver = MMIKSolver(
            motion.character, limits, ground_height_fn(terrain), weights, params
        )
        self.dt_s = deltas.dt_s
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next state starts a new motion (after a jump in time or
        place, such as an env reset)."""
        self._previous: tuple[np.ndarray, np.ndarray] | None = None
        self._last_velocity: np.ndarray | None = None
        n_feet = self._contact_ids.shape[0]
        self._last_stance: list[np.ndarray | None] = [None] * n_feet
        self._swing: list[_Swing | None] = [None] * n_feet

    def _contact_points(self, q: np.ndarray) -> np.ndarray:
        """(F, K, 3) world contact-frame positions of pose ``q``."""
        pin.framesForwardKinematics(self.model, self._data, q)
        out = np.empty((*self._contact_ids.shape, 3))
        for (j, k), fid in np.ndenumerate(self._contact_ids):
            out[j, k] = self._data.oMf[int(fid)].translation
        return out

    def _pose_target(self, state: SrbState) -> np.ndarray:
        """x_bar: the reference pose at tau moved onto the SRB frame times Delta T (eq. 6)."""
        tau = float(state.reference_time_s)
        delta = self.deltas.at(float(state.phase_rad))
        now = sample_reference(self.ref, tau)
        target = srb_frame(state.com_pos_m, state.rot) * pin.exp6(delta.com_frame[0])
        q_ref = self._reference.poses(np.array([tau]))[0]
        return align_pose(q_ref, srb_frame(now.com_pos_m[0], now.rot[0]), target)

    def _foot_targets(self, state: SrbState, ref_points_m: np.ndarray) -> np.ndarray:
        """(F, K, 3) contact targets: stance as in the batch, swing as the module says."""
        tau = float(state.reference_time_s)
        out = np.empty_like(ref_points_m)
        for j, in_stance in enumerate(np.asarray(state.contact, dtype=bool)):
            ref = ref_points_m[j]
            srb_points = np.asarray(state.contact_points_m[j], dtype=float)
            if in_stance:
                forward = ref[0] - ref[-1]
                turn = float(state.foot_yaw_rad[j]) - np.arctan2(forward[1], forward[0])
                turn = (turn + np.pi) % (2 * np.pi) - np.pi
                out[j] = stance_points(srb_points[None], ref[None], np.array([turn]))[0]
                self._last_stance[j], self._swing[j] = out[j], None
                continue
            swing = self._swing[j]
            if swing is None:  # lift-off (or a swing under way at the first state)
                start = ref if self._last_stance[j] is None else self._last_stance[j]
                touchdown = float(self._clock.next_touchdowns_s(tau)[j])
                swing = self._swing[j] = _Swing(start, ref.copy(), tau, touchdown)
            s = swing.share(tau)
            out[j] = (1 - s) * swing.start_m + s * srb_points
            out[j, :, 2] += ref[:, 2] - swing.ref_lift_m[:, 2]
        return out

    def step(self, state: SrbState) -> tuple[np.ndarray, bool]:
        """The pose (nq,) for ``state`` and whether its solve converged."""
        pose = self._pose_target(state)
        if self._previous is None:
            pose_vel = np.zeros(self.model.nv)
        else:
            pose_vel = pin.difference(self.model, self._previous[1], pose) / self.dt_s
        heading = yaw_matrix(float(yaw_of(state.rot)))
        dv = self.deltas.at(float(state.phase_rad)).centroidal_vel[0].reshape(2, 3)
        velocity = np.concatenate([state.lin_vel_mps, state.ang_vel_radps])
        velocity = velocity + (dv @ heading.T).ravel()  # Ad_{R_y} Delta v (eq. 8)
        # the backward difference meets the mean of the two frames' targets (mmik.targets)
        last = velocity if self._last_velocity is None else self._last_velocity
        self._last_velocity = velocity
        frame = FrameTargets(
            pose,
            pose_vel,
            self._foot_targets(state, self._contact_points(pose)),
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
