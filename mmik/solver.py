"""Momentum-mapped IK (supplement eq. 9): one full-body pose per frame, by Gauss-Newton.

E(x) = sum_jk ||C^jk(x) - c_target^jk||^2                      (contact points)
     + w_g ||I_f^-1 J_m (x - x_bar)||^2                         (momentum-mapped pose)
     + w_m ||I_f^-1 J_m x_dot - v_target||^2                    (centroidal velocity)
     + w_p ||v_p - N_p J_p x_dot||_+^2                          (push; one-sided)
     + w_v ||x_dot - x_bar_dot||^2 + w_r ||x - x_bar||^2         (regularisers)

with x - x_bar = ``pin.difference(x_bar, x)`` (tangent at x_bar), x_dot the backward
difference ``pin.difference(x_prev, x) / dt`` and ||r||_+ = max(r, 0). Each iteration
linearises every residual at the current x (I_f^-1 J_m held fixed over the step; the
difference Jacobians from ``pin.dDifference``; contact and push Jacobians from
``getFrameJacobian`` in LOCAL_WORLD_ALIGNED, after one ``computeJointJacobians``),
solves the damped normal equations (H + lambda 1) delta = -g (Levenberg-Marquardt
with a fixed damping) and steps on the configuration's Lie group with
``pin.integrate``. Frames are warm-started from the previous frame's solution, so one
or two iterations suffice. The first frame has no x_prev: its velocity terms are off.

Units: residuals in m (contacts, momentum-mapped pose), m/s and rad/s (velocities),
rad or m per generalized coordinate (regularisers); the weights are dimensionless
factors on those squares.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mmik.centroidal import centroidal_map
from srb_env.character import Character

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True)
class MMIKWeights:
    """Weights of eq. 9 (the contact term has weight 1).

    Attributes:
        momentum_pose: w_g, on the COM displacement (m) and average rotation (rad) that
            the change from x_bar to x would cause.
        centroidal_velocity: w_m, on the centroidal velocity error (m/s, rad/s); at 30
            fps a 1 cm per-frame COM error is a 0.3 m/s velocity error.
        push: w_p, on the pushed point's speed shortfall along the force (m/s).
        velocity: w_v, on x_dot - x_bar_dot per coordinate (m/s, rad/s).
        pose: w_r, on x - x_bar per coordinate (m, rad).
    """

    momentum_pose: float = 1.0
    centroidal_velocity: float = 1e-3
    push: float = 0.1
    velocity: float = 1e-5
    pose: float = 1e-2


@dataclass(frozen=True)
class SolverParams:
    """Iteration settings.

    Attributes:
        max_iterations: Gauss-Newton iterations per frame at most.
        step_tolerance: stop when the step's largest coordinate is below this (m or rad).
        damping: Levenberg-Marquardt lambda added to the normal matrix's diagonal.
        push_speed_mps_per_n: v_p = this times the push force's magnitude (the
            supplement's "heuristic speed threshold in proportion to the force").
    """

    max_iterations: int = 3
    step_tolerance: float = 1e-3
    damping: float = 1e-6
    push_speed_mps_per_n: float = 1e-3


class MMIKSolver:
    """Solves eq. 9 frame by frame for one character (state: pinocchio ``Data``, buffers).

    Args:
        character: the full-body character; its feet's contact frames are the C^jk.
        weights: eq. 9 weights.
        params: iteration settings.
    """

    def __init__(
        self,
        character: Character,
        weights: MMIKWeights | None = None,
        params: SolverParams | None = None,
    ) -> None:
        self.model = character.model
        self.data = self.model.createData()
        self.weights = weights or MMIKWeights()
        self.params = params or SolverParams()
        self.contact_ids = [int(i) for i in character.contact_frame_ids().ravel()]
        #: Frames a push can be applied at: every frame but the universe.
        self.push_candidates = list(range(1, len(self.model.frames)))
        nv = self.model.nv
        self._zero_v = np.zeros(nv)
        self._damping = self.params.damping * np.eye(nv)

    def nearest_frame(self, q: np.ndarray, point_m: np.ndarray) -> int:
        """Id of the frame of pose ``q`` nearest ``point_m`` (3,) (the pushed point)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        dist = [
            np.linalg.norm(self.data.oMf[f].translation - point_m) for f in self.push_candidates
        ]
        return self.push_candidates[int(np.argmin(dist))]

    def solve(
        self,
        x_init: np.ndarray,
        pose: np.ndarray,
        pose_vel: np.ndarray,
        contact_points_m: np.ndarray,
        centroidal_vel: np.ndarray,
        x_prev: np.ndarray | None,
        dt_s: float,
        push_force_n: np.ndarray | None = None,
        push_frame: int | None = None,
    ) -> tuple[np.ndarray, int]:
        """Minimise eq. 9 for one frame.

        Args:
            x_init: (nq,) starting pose (the previous frame's solution, or x_bar).
            pose: (nq,) x_bar.
            pose_vel: (nv,) x_bar_dot.
            contact_points_m: (F, K, 3) contact targets, world.
            centroidal_vel: (6,) centroidal velocity target [m/s, rad/s], world.
            x_prev: (nq,) previous frame's pose, or None (velocity terms off).
            dt_s: frame time.
            push_force_n: (3,) external force, or None / zero (push term off).
            push_frame: frame id of the pushed point (see ``nearest_frame``).

        Returns:
            The pose (nq,) and the number of iterations taken.
        """
        model, data, w = self.model, self.data, self.weights
        targets = contact_points_m.reshape(-1, 3)
        push = None
        if x_prev is not None and push_force_n is not None and push_frame is not None:
            magnitude = float(np.linalg.norm(push_force_n))
            if magnitude > 0.0:
                push = (push_force_n / magnitude, self.params.push_speed_mps_per_n * magnitude)
        x = x_init.copy()
        iteration = 0
        while iteration < self.params.max_iterations:
            iteration += 1
            pin.computeJointJacobians(model, data, x)
            pin.updateFramePlacements(model, data)
            hess = self._damping.copy()
            grad = np.zeros(model.nv)
            for fid, target in zip(self.contact_ids, targets, strict=True):  # contact term
                jac = pin.getFrameJacobian(model, data, fid, _LWA)[:3]
                hess += jac.T @ jac
                grad += jac.T @ (data.oMf[fid].translation - target)
            if push is not None:  # read while data.J is this iteration's (before ccrba)
                push_jac = pin.getFrameJacobian(model, data, push_frame, _LWA)[:3]
            mapping = centroidal_map(model, data, x, self._zero_v)  # I_f^-1 J_m at x
            dev = pin.difference(model, pose, x)  # x - x_bar
            d_dev = pin.dDifference(model, pose, x, pin.ARG1)
            jac_g = mapping @ d_dev
            hess += w.momentum_pose * (jac_g.T @ jac_g) + w.pose * (d_dev.T @ d_dev)
            grad += w.momentum_pose * (jac_g.T @ (mapping @ dev)) + w.pose * (d_dev.T @ dev)
            if x_prev is not None:
                x_dot = pin.difference(model, x_prev, x) / dt_s
                d_dot = pin.dDifference(model, x_prev, x, pin.ARG1) / dt_s
                jac_m = mapping @ d_dot
                hess += w.centroidal_velocity * (jac_m.T @ jac_m) + w.velocity * (d_dot.T @ d_dot)
                grad += w.centroidal_velocity * (jac_m.T @ (mapping @ x_dot - centroidal_vel))
                grad += w.velocity * (d_dot.T @ (x_dot - pose_vel))
                if push is not None:
                    direction, speed = push
                    shortfall = speed - direction @ (push_jac @ x_dot)
                    if shortfall > 0.0:  # the one-sided norm
                        row = -(direction @ push_jac) @ d_dot
                        hess += w.push * np.outer(row, row)
                        grad += w.push * shortfall * row
            step = -np.linalg.solve(hess, grad)
            x = pin.integrate(model, x, step)
            if np.abs(step).max() < self.params.step_tolerance:
                break
        return x, iteration
