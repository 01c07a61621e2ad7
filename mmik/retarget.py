"""SRB rollout to full-body motion: targets (``mmik.targets``) then eq. 9 frame by frame.

Frames that do not converge within ``SolverParams.max_iterations`` are flagged in
``RetargetResult.converged`` and reported with a ``warnings.warn``.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from mmik.deltas import Deltas
from mmik.fullbody_reference import FullBodyReference
from mmik.ground import ground_height_fn
from mmik.limits import JointLimits, limits_from_clip
from mmik.resample import resample_rollout
from mmik.solver import FrameTargets, MMIKSolver, MMIKWeights, SolverParams
from mmik.targets import ClipTargets, Targets, rollout_targets
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB
from srb_env.rollout_file import Rollout

#: Rollouts longer than this many output frames show a progress bar (when asked).
PROGRESS_MIN_FRAMES = 150


@dataclass(frozen=True, eq=False)
class RetargetResult:
    """A retargeted full-body motion.

    Attributes:
        q: (N, nq) configurations, one per output frame.
        dt_s: output frame time.
        rollout: the input rollout resampled at ``dt_s`` (what ``q`` matches, frame by frame).
        targets: the eq. 9 targets of each frame.
        iterations: (N,) solver iterations taken per frame.
        converged: (N,) whether each frame's solve converged.
        limits: the joint limits the poses were kept in.
    """

    q: np.ndarray
    dt_s: float
    rollout: Rollout
    targets: Targets
    iterations: np.ndarray
    converged: np.ndarray
    limits: JointLimits

    @property
    def time_s(self) -> np.ndarray:
        return self.rollout.time_s


def solve_frame(
    solver: MMIKSolver,
    frame: FrameTargets,
    push_point_m: np.ndarray,
    previous: tuple[np.ndarray, np.ndarray] | None,
    dt_s: float,
) -> tuple[np.ndarray, int, bool]:
    """Eq. 9 for one frame (``frame.push_frame`` is chosen here), warm-started.

    Args:
        solver: the solver of the character.
        frame: the frame's targets.
        push_point_m: (3,) where ``frame.push_force_n`` acts (any point when it is zero);
            the push term acts at the warm start's frame nearest it.
        previous: (x, x_bar) of the previous frame, or None at the first frame. The warm
            start is that solution moved as x_bar moved over the frame; x_bar at the first.
        dt_s: frame time.

    Returns:
        The pose (nq,), the iterations taken and whether the frame converged.
    """
    model = solver.model
    x_prev = None
    x = frame.pose
    if previous is not None:
        x_prev, last_pose = previous
        x = pin.integrate(model, x_prev, pin.difference(model, last_pose, frame.pose))
    if np.linalg.norm(frame.push_force_n) > 0.0:
        frame = dataclasses.replace(frame, push_frame=solver.nearest_frame(x, push_point_m))
    return solver.solve(x, frame, x_prev, dt_s)


def retarget(
    rollout: Rollout,
    motion: Motion,
    ref: ReferenceSRB,
    deltas: Deltas,
    weights: MMIKWeights | None = None,
    params: SolverParams | None = None,
    progress: bool = False,
    more_clips: tuple[tuple[Motion, ReferenceSRB, Deltas], ...] = (),
) -> RetargetResult:
    """Full-body poses for ``rollout`` at the deltas' frame time ``deltas.dt_s``.

    The caller checks that rollout, motion and deltas belong together (``mmik.identity``).

    Args:
        rollout: the SRB rollout (any step time; resampled).
        motion: the reference clip; ``ref`` its reference SRB.
        deltas: eq. 6-8 deltas (``Deltas.without_com_and_velocity`` for section 6.3's off).
        weights, params: solver settings (defaults documented there).
        progress: show a tqdm bar on rollouts of more than ``PROGRESS_MIN_FRAMES`` frames.
        more_clips: (clip, reference, deltas) of controllers 1, 2, ... of a rollout that
            blends controllers (``meta["controllers"]``; the first is ``motion``'s); their
            deltas at the same frame time. The joint limits then span every clip's.

    Raises:
        ValueError: the rollout names more controllers than clips are given, or deltas
            at different frame times.
    """
    dt = deltas.dt_s
    clips = ((motion, ref, deltas), *more_clips)
    count = len(rollout.meta.get("controllers", [None]))
    if count > len(clips) or any(abs(d.dt_s - dt) > 1e-12 for _, _, d in clips):
        raise ValueError(
            f"the rollout blends {count} controllers: give each one's clip, reference and "
            f"deltas at one frame time (got {len(clips)})"
        )
    roll = resample_rollout(rollout, dt)
    model = motion.character.model
    targets = rollout_targets(
        roll, motion.character, [ClipTargets(FullBodyReference(m, r), r, d) for m, r, d in clips]
    )
    limits = limits_from_clip(model, np.concatenate([m.q for m, _, _ in clips]))
    ground = ground_height_fn(rollout.terrain_config)
    solver = MMIKSolver(motion.character, limits, ground, weights, params)
    n = roll.num_steps
    q = np.empty((n, model.nq))
    iterations = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    frames = range(n)
    if progress and n > PROGRESS_MIN_FRAMES:
        frames = tqdm(frames, desc="mmik", unit="frame")
    for t in frames:
        frame = FrameTargets(
            targets.pose[t],
            targets.pose_vel[t],
            targets.contact_points_m[t],
            targets.step_centroidal_vel[t],
            targets.push_force_n[t],
            None,
            roll.contact[t],
            targets.hand_points_m[t] if targets.hands_on_box[t] else None,
        )
        previous = (q[t - 1], targets.pose[t - 1]) if t > 0 else None
        q[t], iterations[t], converged[t] = solve_frame(
            solver, frame, targets.push_point_m[t], previous, dt
        )
    if not converged.all():
        bad = np.flatnonzero(~converged)
        warnings.warn(
            f"mmik: {len(bad)} of {n} frames did not converge in "
            f"{solver.params.max_iterations} iterations (first: {bad[:5].tolist()})",
            stacklevel=2,
        )
    return RetargetResult(q, dt, roll, targets, iterations, converged, limits)
