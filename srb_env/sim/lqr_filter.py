"""LQR mass-particle filter for the swing-foot state (supplement section 1.2, eqs. 2-3).

Each filtered scalar (a foot's x, y, or heading) is a unit-mass particle on a line, the
double integrator ``s = (x, xdot)``, ``sdot = A s + B u`` with ``A = [[0, 1], [0, 0]]``,
``B = (0, 1)``, driven by the LQR law ``u = -K (s - s_d)`` towards ``s_d = (x_target, 0)``.
K minimises ``J = int s^T Q s + u^T R u dt`` with ``Q = diag(10^alpha, q_vel)``; the
supplement sets alpha = 8.

Choices this project makes (the supplement gives only alpha):

* ``R = 1``: only the ratios Q/R matter (scaling Q and R together leaves K unchanged),
  so R fixes the units: u is an acceleration (unit mass).
* ``q_vel = 2 sqrt(10^alpha R)`` by default, which makes the closed loop critically
  damped: characteristic polynomial ``s^2 + k2 s + k1`` with ``k1 = sqrt(q_pos / R)``
  and ``k2 = sqrt(q_vel / R + 2 k1) = 2 sqrt(k1)``. A step of the target is then followed
  without overshoot (a foot never swings past its landing spot and slides back), with
  time constant ``1 / sqrt(k1) = 10^(-alpha/4)`` s (10 ms at alpha = 8). ``q_vel = 0``
  gives damping 1/sqrt(2) and a 4.3% overshoot.

Between target changes the target is constant, so the closed loop
``d/dt (s - s_d) = (A - B K)(s - s_d)`` (note ``A s_d = 0``) is integrated exactly: the
zero-order-hold step is ``s' = s_d + Phi (s - s_d)`` with ``Phi = expm((A - B K) dt)``,
computed once per distinct dt. Position and velocity are continuous in time whatever the
target does, i.e. the filtered path is C1 (C2 between target jumps).

Headings are angles, so their particles are "periodic": the error ``x - x_target`` is
wrapped to [-pi, pi) before the step (the particle turns the short way) and the output
angle is wrapped too. The supplement expresses the foot heading relative to the SRB's
facing direction (yaw_of(R_srb)) to stay away from the wrap; the caller converts with
``wrap_angle(foot_yaw - srb_yaw)`` before and adds ``srb_yaw`` back after.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from srb_env.compiled import inner_kernel
from srb_env.spatial import wrap_angle_one

#: Supplement section 1: "alpha ... is experimentally set to 8".
DEFAULT_ALPHA = 8.0

_A = np.array([[0.0, 1.0], [0.0, 0.0]])
_B = np.array([[0.0], [1.0]])


def critical_velocity_weight(q_pos: float, r_force: float) -> float:
    """q_vel = 2 sqrt(q_pos R), the velocity weight giving a critically damped loop."""
    return 2.0 * math.sqrt(q_pos * r_force)


def lqr_gain(q_pos: float, q_vel: float, r_force: float) -> np.ndarray:
    """(2,) LQR gain K = R^-1 B^T P of the double integrator, P from the continuous ARE.

    Args:
        q_pos: weight of x^2 (1/s^4 relative to R: Q_0 = 10^alpha in the supplement).
        q_vel: weight of xdot^2, >= 0.
        r_force: weight of u^2, > 0.
    """
    if not (q_pos > 0 and q_vel >= 0 and r_force > 0):
        raise ValueError(
            f"need q_pos > 0, q_vel >= 0, r_force > 0; got {q_pos}, {q_vel}, {r_force}"
        )
    riccati = scipy.linalg.solve_continuous_are(
        _A, _B, np.diag([q_pos, q_vel]), np.array([[r_force]])
    )
    return (_B.T @ riccati / r_force).ravel()


def lqr_gain_closed_form(q_pos: float, q_vel: float, r_force: float) -> np.ndarray:
    """(2,) the same gain in closed form: (sqrt(q_pos/R), sqrt(q_vel/R + 2 sqrt(q_pos/R)))."""
    k1 = math.sqrt(q_pos / r_force)
    return np.array([k1, math.sqrt(q_vel / r_force + 2.0 * k1)])


def closed_loop_transition(gain: np.ndarray, dt_s: float) -> np.ndarray:
    """(2, 2) Phi = expm((A - B K) dt): the exact step of the error s - s_d over dt_s."""
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s}")
    return scipy.linalg.expm((_A - _B @ np.asarray(gain).reshape(1, 2)) * dt_s)


@inner_kernel
def filter_step(
    state: np.ndarray, target: np.ndarray, transition: np.ndarray, periodic: np.ndarray
) -> np.ndarray:
    """Advance many particles by one zero-order-hold step (pure function).

    Args:
        state: (n, 2) particles (position, velocity); positions in m or rad.
        target: (n,) target positions, held constant over the step.
        transition: (2, 2) closed-loop transition Phi for the step length.
        periodic: (n,) bool, True for angle particles (error and output wrapped).

    Returns:
        (n, 2) new states.
    """
    out = np.empty((state.shape[0], 2))
    for i in range(state.shape[0]):
        error, rate = state[i, 0] - target[i], state[i, 1]
        if periodic[i]:
            error = wrap_angle_one(error)
        position = transition[0, 0] * error + transition[0, 1] * rate + target[i]
        out[i, 0] = wrap_angle_one(position) if periodic[i] else position
        out[i, 1] = transition[1, 0] * error + transition[1, 1] * rate
    return out


class LqrParticleFilter:
    """Precomputed gain and per-dt transitions for a set of filtered particles.

    Args:
        periodic: (n,) bool per particle, True for angles (e.g. 2 feet x (x, y, heading)
            is ``[False, False, True] * 2``).
        alpha: Q_0 = 10^alpha (supplement: 8).
        q_vel: velocity weight; None for the critically damped 2 sqrt(10^alpha R).
        r_force: control weight R.
    """

    def __init__(
        self,
        periodic: np.ndarray,
        alpha: float = DEFAULT_ALPHA,
        q_vel: float | None = None,
        r_force: float = 1.0,
    ):
        if not math.isfinite(alpha):
            raise ValueError(f"alpha must be finite, got {alpha}")
        q_pos = 10.0**alpha
        if q_vel is None:
            q_vel = critical_velocity_weight(q_pos, r_force)
        self.periodic = np.asarray(periodic, dtype=bool).copy()
        if self.periodic.ndim != 1:
            raise ValueError(f"periodic must be 1-D, got shape {self.periodic.shape}")
        self.gain = lqr_gain(q_pos, q_vel, r_force)
        self._transitions: dict[float, np.ndarray] = {}

    @property
    def n_particles(self) -> int:
        """Number of particles n."""
        return self.periodic.size

    def transition(self, dt_s: float) -> np.ndarray:
        """(2, 2) Phi for ``dt_s``, computed on first use and cached."""
        phi = self._transitions.get(dt_s)
        if phi is None:
            phi = self._transitions[dt_s] = closed_loop_transition(self.gain, dt_s)
        return phi

    def step(self, state: np.ndarray, target: np.ndarray, dt_s: float) -> np.ndarray:
        """(n, 2) particles advanced by ``dt_s`` towards ``target`` (n,); see filter_step."""
        state = np.asarray(state, dtype=float)
        target = np.asarray(target, dtype=float)
        if state.shape != (self.n_particles, 2) or target.shape != (self.n_particles,):
            raise ValueError(
                f"expected state ({self.n_particles}, 2) and target ({self.n_particles},), "
                f"got {state.shape} and {target.shape}"
            )
        return filter_step(state, target, self.transition(dt_s), self.periodic)
