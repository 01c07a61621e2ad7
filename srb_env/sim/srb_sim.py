"""One step of the SRB simulation: desired acceleration -> contact QP -> integration.

The desired acceleration (docs/simulation.md, "Desired acceleration") is a PD law towards the
reference SRB frame, shifted by the policy through ``v_target``; the contact QP
(:mod:`srb_env.sim.contact_qp`) turns it into ground-reaction forces inside the friction
pyramids, and :func:`srb_env.sim.rigid_body.integrate` advances the body with those forces
plus gravity and any external wrench (a push, a box).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from srb_env.compiled import inner_kernel, specialise
from srb_env.sim.contact_qp import ContactQp, ContactQpSettings, ContactSolution
from srb_env.sim.rigid_body import (
    RigidBodyParams,
    RigidBodyState,
    StateRecord,
    integrate_arrays,
)
from srb_env.spatial import mat3_mul, so3_log_one

#: The authors' code: kp 120 (walk) to 340 (1/s^2), kd 35 (1/s), clamped at +-400.
DEFAULT_KP = 120.0
DEFAULT_KD = 35.0
DEFAULT_ACC_LIMIT = 400.0


class PdGains(NamedTuple):
    """Gains of the PD law towards the reference (a record for the compiled kernels).

    Attributes:
        kp: stiffness (1/s^2), >= 0.
        kd: damping (1/s), >= 0.
        acc_limit: per-component clamp of the desired acceleration (m/s^2, rad/s^2).
        kp_yaw, kd_yaw: the stiffness and damping of the yaw row alone (world z
            rotation), which turns the body about the vertical where the other five
            rows balance it (docs/steering.md, "Stiffer yaw").
    """

    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    acc_limit: float = DEFAULT_ACC_LIMIT
    kp_yaw: float = DEFAULT_KP
    kd_yaw: float = DEFAULT_KD


#: The authors' gains on every row.
DEFAULT_GAINS = PdGains()


def pd_gains(
    kp: float, kd: float, kp_yaw: float | None = None, kd_yaw: float | None = None
) -> PdGains:
    """The PD law's gains (floats, the default clamp): the yaw row's ``kp_yaw``,
    ``kd_yaw``, or ``kp``, ``kd`` where they are None."""
    kp, kd = float(kp), float(kd)
    return PdGains(
        kp,
        kd,
        DEFAULT_ACC_LIMIT,
        kp if kp_yaw is None else float(kp_yaw),
        kd if kd_yaw is None else float(kd_yaw),
    )


def desired_acceleration(
    state: RigidBodyState,
    ref_position_m: np.ndarray,
    ref_rotation: np.ndarray,
    target_velocity: np.ndarray,
    gains: PdGains = DEFAULT_GAINS,
) -> np.ndarray:
    """qdd_des = clamp(kp * e_pose + kd * (v_target - v), +-limit), (6,), world frame,
    with the yaw-row gains in the world z rotation row.

    ``e_pose`` is the pose error of the reference frame T_ref relative to the SRB frame T,
    taken as the rotation-decoupled log: ``(p_ref - p, log(R_ref R^T))``, the position
    error and the rotation vector carrying R to R_ref, both in world axes (the SO(3) log
    of the relative rotation ``R^T R_ref`` expressed in world axes). It differs from the
    full SE(3) log only by the coupling of translation into rotation, which would make the
    COM's linear PD depend on the orientation error. All terms are world frame, like the
    QP's qdd.

    Args:
        state: current SRB state.
        ref_position_m: (3,) reference COM position, world frame, m.
        ref_rotation: (3, 3) reference SRB orientation (body to world).
        target_velocity: (6,) target (linear m/s, angular rad/s), world frame: the
            reference velocity plus the policy's offsets.
        gains: kp (1/s^2), kd (1/s), the per-component clamp (m/s^2 and rad/s^2) and the
            yaw row's kp, kd.

    Returns:
        (6,) desired (dv/dt, dw/dt), world frame.
    """
    return pd_acceleration(
        state.record,
        np.asarray(ref_position_m, dtype=float),
        np.asarray(ref_rotation, dtype=float),
        np.asarray(target_velocity, dtype=float),
        PdGains(*(float(g) for g in gains)),
    )


@inner_kernel
def pd_acceleration(
    body: StateRecord,
    ref_position_m: np.ndarray,
    ref_rotation: np.ndarray,
    target_velocity: np.ndarray,
    gains: PdGains,
) -> np.ndarray:
    """The compiled law of :func:`desired_acceleration`; (6,), world frame.

    Args:
        body: the SRB state.
        ref_position_m, ref_rotation: reference COM (3,) and orientation (3, 3).
        target_velocity: (6,) target velocity (m/s, rad/s).
        gains: kp, kd, the clamp and the yaw row's kp, kd.
    """
    out = np.empty(6)
    rotation_error = so3_log_one(mat3_mul(ref_rotation, body.rotation.T))
    for i in range(3):  # loops, not array expressions: each of those costs compile time
        out[i] = ref_position_m[i] - body.position_m[i]
        out[3 + i] = rotation_error[i]
    limit = gains.acc_limit
    for i in range(6):
        vel = body.linear_velocity_mps[i] if i < 3 else body.angular_velocity_radps[i - 3]
        kp, kd = (gains.kp_yaw, gains.kd_yaw) if i == 5 else (gains.kp, gains.kd)
        acc = kp * out[i] + kd * (target_velocity[i] - vel)
        # Explicit comparisons keep a NaN (the QP then rejects it by name), as np.clip.
        if acc > limit:
            acc = limit
        elif acc < -limit:
            acc = -limit
        out[i] = acc
    return out


class SrbSimulator:
    """Owns the SRB state and its contact QP; ``step`` advances both by one QP step.

    Args:
        params: inertial parameters of the SRB.
        state: initial state (copied).
        qp_settings: contact QP settings (friction, weights, solver).
    """

    def __init__(
        self,
        params: RigidBodyParams,
        state: RigidBodyState,
        qp_settings: ContactQpSettings | None = None,
    ):
        self.params = params
        self.state = state.copy()
        self.qp = ContactQp(params, qp_settings)
        self._body = tuple(params.record)  # the integrator's record (rigid_body.integrate)
        self._integrate = specialise(
            integrate_arrays, self._body, tuple(self.state.record), np.zeros(6), 0.0
        )

    def reset(self, state: RigidBodyState) -> None:
        """Replace the state (copied); the QP's next solve starts cold."""
        self.state = state.copy()
        self.qp.reset()

    def step(
        self,
        qdd_des: np.ndarray,
        points_m: np.ndarray,
        active: np.ndarray,
        normals: np.ndarray,
        dt_s: float,
        external_wrench: np.ndarray | None = None,
    ) -> ContactSolution:
        """Solve the contact QP and integrate one step of ``dt_s`` seconds.

        Args:
            qdd_des: (6,) desired acceleration, world frame (see desired_acceleration).
            points_m: (N, 3) contact point positions, world frame, m.
            active: (N,) bool, True for stance points.
            normals: (N, 3) terrain unit normals at the points.
            dt_s: step length (s), > 0 (the env: 1/120).
            external_wrench: (6,) wrench held over the step besides the contacts' and
                gravity (force N, torque about the COM N m, world frame): a push
                (:func:`srb_env.sim.rigid_body.wrench_of_point_force`), a box's reaction;
                None for none. The QP knows it.

        Returns:
            The step's QP solution: contact forces, the acceleration applied over the
            step (the external wrench included: the full Newton-Euler acceleration) and
            the report.
        """
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        state = self.state
        sol = self.qp.solve(state, qdd_des, points_m, active, normals, external_wrench)
        # The wrench held over the step: the contacts' plus the external one (gravity is
        # added by integrate), so the step's momentum change is exactly its impulse.
        total = sol.contact_wrench
        if external_wrench is not None:
            total = total + external_wrench
        self._integrate(self._body, tuple(state.record), total, float(dt_s))
        return sol
