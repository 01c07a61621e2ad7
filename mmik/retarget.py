"""SRB rollout to full-body motion: targets (``mmik.targets``) then eq. 9 frame by frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from mmik.deltas import Deltas
from mmik.fullbody_reference import FullBodyReference
from mmik.resample import resample_rollout
from mmik.solver import MMIKSolver, MMIKWeights, SolverParams
from mmik.targets import Targets, rollout_targets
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
        iterations: (N,) Gauss-Newton iterations taken per frame.
    """

    q: np.ndarray
    dt_s: float
    rollout: Rollout
    targets: Targets
    iterations: np.ndarray

    @property
    def time_s(self) -> np.ndarray:
        return self.rollout.time_s


def retarget(
    rollout: Rollout,
    motion: Motion,
    ref: ReferenceSRB,
    deltas: Deltas,
    weights: MMIKWeights | None = None,
    params: SolverParams | None = None,
    progress: bool = False,
) -> RetargetResult:
    """Full-body poses for ``rollout`` at the deltas' frame time ``deltas.dt_s``.

    The caller checks that rollout, motion and deltas belong together (``mmik.identity``).

    Args:
        rollout: the SRB rollout (any step time; resampled).
        motion: the reference clip; ``ref`` its reference SRB.
        deltas: eq. 6-8 deltas (``Deltas.without_com_and_velocity`` for section 6.3's off).
        weights, params: solver settings (defaults documented there).
        progress: show a tqdm bar on rollouts of more than ``PROGRESS_MIN_FRAMES`` frames.
    """
    dt = deltas.dt_s
    roll = resample_rollout(rollout, dt)
    model = motion.character.model
    targets = rollout_targets(roll, model, FullBodyReference(motion, ref), ref, deltas)
    solver = MMIKSolver(motion.character, weights, params)
    n = roll.num_steps
    q = np.empty((n, model.nq))
    iterations = np.zeros(n, dtype=int)
    x_prev = None
    x = targets.pose[0]
    pushed = np.linalg.norm(targets.push_force_n, axis=1) > 0.0
    frames = range(n)
    if progress and n > PROGRESS_MIN_FRAMES:
        frames = tqdm(frames, desc="mmik", unit="frame")
    for t in frames:
        if t > 0:  # warm start: the previous solution moved as x_bar moves over the frame
            x = pin.integrate(model, x, pin.difference(model, targets.pose[t - 1], targets.pose[t]))
        push_frame = solver.nearest_frame(x, targets.push_point_m[t]) if pushed[t] else None
        x, iterations[t] = solver.solve(
            x,
            targets.pose[t],
            targets.pose_vel[t],
            targets.contact_points_m[t],
            targets.centroidal_vel[t],
            x_prev,
            dt,
            targets.push_force_n[t],
            push_frame,
        )
        q[t] = x
        x_prev = x
    return RetargetResult(q=q, dt_s=dt, rollout=roll, targets=targets, iterations=iterations)
