"""State and Newton-Euler dynamics of the single rigid body (SRB), and its integrator.

Conventions (world frame z-up, SI units):

* Generalized velocity ``qd = (v, w)``: COM linear velocity v (m/s) and angular velocity
  w (rad/s), **both in the world frame**. The generalized acceleration is
  ``qdd = (dv/dt, dw/dt)`` in the same frame (m/s^2, rad/s^2).
* Wrenches are ``(force (N), torque about the COM (N m))``, world frame.
* Equations of motion ``M(q) qdd + b(q, qd) = sum of wrenches`` with

      M = blockdiag(m I_3, I_w),        I_w = R I_b R^T
      b = (-m g_vec, w x I_w w)

  i.e. gravity lives in ``b`` (as ``-m g_vec`` with ``g_vec = (0, 0, -g)``), and the right
  hand side holds only the contact and external wrenches. The angular row is the
  world-frame Euler equation ``I_w dw/dt + w x I_w w = tau``, which is exactly
  ``dL/dt = tau`` for the angular momentum ``L = I_w w`` about the COM.

Compiled kernels read the parameters and the state as records (:class:`BodyRecord`,
:class:`StateRecord`), which they receive as plain tuples, ``tuple(record)``, and rebuild
by name with ``Record(*values)``: numba's dispatcher types a plain tuple argument in C but
a NamedTuple in Python (measured ~0.6 us more per record and call).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import inner_kernel
from srb_env.spatial import cross_one, mat3_mul, mat3_tvec, mat3_vec, so3_exp_one

#: Standard gravity (m/s^2).
STANDARD_GRAVITY = 9.80665


class StateRecord(NamedTuple):
    """The SRB state's arrays as compiled kernels read them (shapes of RigidBodyState)."""

    position_m: np.ndarray
    rotation: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray


class BodyRecord(NamedTuple):
    """The SRB's inertial parameters as compiled kernels read them (see RigidBodyParams).

    Attributes:
        mass_kg: m (kg).
        gravity_mps2: g (m/s^2), along -z.
        inertia_body_kgm2: (3, 3) I_b, body frame.
        inertia_body_inv: (3, 3) I_b^-1.
    """

    mass_kg: float
    gravity_mps2: float
    inertia_body_kgm2: np.ndarray
    inertia_body_inv: np.ndarray


@dataclass(frozen=True)
class RigidBodyState:
    """Kinematic state of the SRB; its arrays are updated in place by ``integrate``.

    The attributes cannot be rebound (the arrays are shared with :attr:`record`); change
    the state by writing into the arrays, or replace the whole state.

    Attributes:
        position_m: (3,) COM position, world frame, m.
        rotation: (3, 3) body-to-world rotation matrix.
        linear_velocity_mps: (3,) COM velocity, world frame, m/s.
        angular_velocity_radps: (3,) angular velocity, world frame, rad/s.
        record: the same arrays as a :class:`StateRecord`, for the compiled kernels.
    """

    position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    linear_velocity_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    angular_velocity_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    record: StateRecord = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        record = StateRecord(
            position_m=_checked(self.position_m, (3,), "position_m"),
            rotation=_checked(self.rotation, (3, 3), "rotation"),
            linear_velocity_mps=_checked(self.linear_velocity_mps, (3,), "linear_velocity_mps"),
            angular_velocity_radps=_checked(
                self.angular_velocity_radps, (3,), "angular_velocity_radps"
            ),
        )
        rotation = record.rotation
        if not np.allclose(rotation.T @ rotation, np.eye(3), atol=1e-6) or (
            np.linalg.det(rotation) < 0
        ):
            raise ValueError("rotation must be a proper rotation matrix (R^T R = I, det R = +1)")
        for name, value in record._asdict().items():
            object.__setattr__(self, name, value)
        object.__setattr__(self, "record", record)

    def copy(self) -> RigidBodyState:
        """Deep copy (the arrays are not shared)."""
        return RigidBodyState(
            self.position_m.copy(),
            self.rotation.copy(),
            self.linear_velocity_mps.copy(),
            self.angular_velocity_radps.copy(),
        )


def _checked(value: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)  # a copy: the state owns its arrays
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


@dataclass(frozen=True)
class RigidBodyParams:
    """Inertial parameters of the SRB.

    Attributes:
        mass_kg: total mass m (kg), > 0.
        inertia_body_kgm2: (3, 3) inertia tensor I_b about the COM in the body frame
            (kg m^2), symmetric positive definite.
        gravity_mps2: magnitude g of gravity along -z (m/s^2), >= 0.
    """

    mass_kg: float
    inertia_body_kgm2: np.ndarray
    gravity_mps2: float = STANDARD_GRAVITY

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass_kg) and self.mass_kg > 0):
            raise ValueError(f"mass_kg must be finite and > 0, got {self.mass_kg}")
        inertia = np.array(self.inertia_body_kgm2, dtype=float)
        if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T):
            raise ValueError("inertia_body_kgm2 must be a symmetric (3, 3) matrix")
        if not np.all(np.linalg.eigvalsh(inertia) > 0):
            raise ValueError("inertia_body_kgm2 must be positive definite")
        if not (np.isfinite(self.gravity_mps2) and self.gravity_mps2 >= 0):
            raise ValueError(f"gravity_mps2 must be finite and >= 0, got {self.gravity_mps2}")
        inertia.setflags(write=False)
        object.__setattr__(self, "inertia_body_kgm2", inertia)
        inv = np.linalg.inv(inertia)
        inv.setflags(write=False)
        record = BodyRecord(
            mass_kg=float(self.mass_kg),
            gravity_mps2=float(self.gravity_mps2),
            inertia_body_kgm2=inertia,
            inertia_body_inv=inv,
        )
        object.__setattr__(self, "_record", record)

    @property
    def inertia_body_inv(self) -> np.ndarray:
        """(3, 3) inverse of I_b (kg^-1 m^-2), computed once."""
        return self._record.inertia_body_inv  # type: ignore[attr-defined]

    @property
    def record(self) -> BodyRecord:
        """The parameters as a :class:`BodyRecord`, for the compiled kernels."""
        return self._record  # type: ignore[attr-defined]

    @property
    def gravity_vector_mps2(self) -> np.ndarray:
        """(3,) gravitational acceleration g_vec = (0, 0, -g), world frame."""
        return np.array([0.0, 0.0, -self.gravity_mps2])


def world_inertia(params: RigidBodyParams, rotation: np.ndarray) -> np.ndarray:
    """I_w = R I_b R^T (kg m^2), (3, 3): the inertia about the COM in world axes."""
    return rotation @ params.inertia_body_kgm2 @ rotation.T


def mass_matrix(params: RigidBodyParams, rotation: np.ndarray) -> np.ndarray:
    """M(q) = blockdiag(m I_3, R I_b R^T), (6, 6), for qdd = (dv/dt, dw/dt) in world axes."""
    out = np.zeros((6, 6))
    out[0, 0] = out[1, 1] = out[2, 2] = params.mass_kg
    out[3:, 3:] = world_inertia(params, rotation)
    return out


def bias_wrench(params: RigidBodyParams, state: RigidBodyState) -> np.ndarray:
    """b(q, qd) = (-m g_vec, w x I_w w), (6,): gravity (N) and gyroscopic torque (N m).

    With ``M qdd + b = sum of contact/external wrenches``; see the module docstring.
    """
    w = state.angular_velocity_radps
    out = np.empty(6)
    out[:3] = -params.mass_kg * params.gravity_vector_mps2
    out[3:] = cross_one(w, world_inertia(params, state.rotation) @ w)
    return out


def linear_momentum(params: RigidBodyParams, state: RigidBodyState) -> np.ndarray:
    """(3,) linear momentum m v (kg m/s), world frame."""
    return params.mass_kg * state.linear_velocity_mps


def angular_momentum(params: RigidBodyParams, state: RigidBodyState) -> np.ndarray:
    """(3,) angular momentum about the COM, L = I_w w (kg m^2/s), world frame."""
    return world_inertia(params, state.rotation) @ state.angular_velocity_radps


def integrate(
    params: RigidBodyParams, state: RigidBodyState, wrench: np.ndarray, dt_s: float
) -> None:
    """Advance ``state`` in place by one semi-implicit Euler step (velocities first).

    ``wrench`` (6,) is the sum of the contact and external wrenches (force N, torque about
    the COM N m, world frame), held constant over the step; gravity is added here. The
    update is:

    1. momenta first: ``m v += dt (f + m g_vec)`` and ``L += dt tau`` with L = I_w(R) w.
       Updating the world-frame angular momentum rather than w is the same Euler equation
       (dL/dt = tau, see the module docstring) but makes every impulse exact: over any
       number of steps the change of m v is sum(f dt) + m g_vec t and the change of L is
       sum(tau dt), to round-off, and L is conserved exactly in torque-free flight.
    2. positions with the new velocities: ``p += dt v`` and ``R <- exp([w_m] dt) R``, where
       w_m = I_w(R_half)^-1 L is the angular velocity at the half-step orientation
       ``R_half = exp([w_0] dt / 2) R``, w_0 = I_w(R)^-1 L (explicit midpoint). With the
       plain w_0 the torque-free energy of an asymmetric body grows steadily (measured
       +27% over 60 s of tumbling at 120 Hz); the midpoint keeps it within 2e-5.
    3. ``w = I_w(R_new)^-1 L`` so that the stored w and L agree in the new orientation.

    ``R`` is re-orthonormalised by one Newton step of the polar decomposition,
    ``R <- R (3 I - R^T R) / 2``, which removes the O(eps) drift of repeated products
    (the exponential itself is orthonormal to round-off).

    Args:
        params: inertial parameters.
        state: state to advance (modified in place).
        wrench: (6,) total non-gravity wrench, world frame.
        dt_s: step length (s), > 0.
    """
    integrate_arrays(
        tuple(params.record), tuple(state.record), np.asarray(wrench, dtype=float), float(dt_s)
    )


@njit(cache=True)
def integrate_arrays(body: tuple, state: tuple, wrench: np.ndarray, dt_s: float) -> None:
    """The compiled step of :func:`integrate` on the state's arrays (updated in place).

    Args:
        body: ``tuple(BodyRecord)`` of the body.
        state: ``tuple(StateRecord)`` of the state to advance (its arrays, world frame).
        wrench: (6,) total non-gravity wrench (N, N m), world frame.
        dt_s: step length (s).
    """
    body, state = BodyRecord(*body), StateRecord(*state)
    velocity = state.linear_velocity_mps
    # Linear: the velocity gets the exact impulse of the step.
    for i in range(3):
        gravity = body.gravity_mps2 if i == 2 else 0.0
        velocity[i] += dt_s * (wrench[i] / body.mass_kg - gravity)
    for i in range(3):
        state.position_m[i] += dt_s * velocity[i]
    # Angular, in momentum form (body-frame products avoid forming I_w explicitly).
    rot = state.rotation.copy()
    inertia, inertia_inv = body.inertia_body_kgm2, body.inertia_body_inv
    ang_mom = mat3_vec(rot, mat3_vec(inertia, mat3_tvec(rot, state.angular_velocity_radps)))
    for i in range(3):  # (element loops compile faster than slices and array expressions)
        ang_mom[i] += dt_s * wrench[3 + i]
    omega = _world_inv_inertia_times(rot, inertia_inv, ang_mom)
    half = mat3_mul(so3_exp_one((0.5 * dt_s) * omega), rot)
    omega = _world_inv_inertia_times(half, inertia_inv, ang_mom)
    rot = mat3_mul(so3_exp_one(dt_s * omega), rot)
    # Polar Newton step R (3 I - R^T R) / 2.
    gram = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            gram[i, j] = (1.5 if i == j else 0.0) - 0.5 * (
                rot[0, i] * rot[0, j] + rot[1, i] * rot[1, j] + rot[2, i] * rot[2, j]
            )
    rot = mat3_mul(rot, gram)
    for i in range(3):
        for j in range(3):
            state.rotation[i, j] = rot[i, j]
    omega = _world_inv_inertia_times(state.rotation, inertia_inv, ang_mom)
    for i in range(3):
        state.angular_velocity_radps[i] = omega[i]


@inner_kernel
def _world_inv_inertia_times(
    rot: np.ndarray, inertia_body_inv: np.ndarray, vec: np.ndarray
) -> np.ndarray:
    """(3,) I_w(R)^-1 v = R I_b^-1 R^T v."""
    return mat3_vec(rot, mat3_vec(inertia_body_inv, mat3_tvec(rot, vec)))


@njit(cache=True)
def wrench_of_point_force(
    position_m: np.ndarray, force_n: np.ndarray, point_m: np.ndarray
) -> np.ndarray:
    """(6,) wrench (F, (point - p) x F) of a force F (N) applied at a world point (m).

    Args:
        position_m: (3,) COM position p, world frame (float64).
        force_n: (3,) force, world frame (float64).
        point_m: (3,) point of application, world frame (float64).
    """
    arm = np.empty(3)
    for i in range(3):  # (element loops compile faster than slices and array expressions)
        arm[i] = point_m[i] - position_m[i]
    torque = cross_one(arm, force_n)
    out = np.empty(6)
    for i in range(3):
        out[i], out[3 + i] = force_n[i], torque[i]
    return out
