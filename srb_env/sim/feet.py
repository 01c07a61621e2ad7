"""Feet of the SRB character: landing targets, LQR-filtered foot state, contact points.

Per foot j (order [left, right]):

* Desired landing position, eq. 1: ``f_check = projZ(p + R_yaw (a_s + o))`` with p the
  simulated COM, R_yaw its heading (rotation about world z only), a_s the policy's
  landing offset (heading frame, m) and o the foot offset vector of eq. 4,
  ``o = R_hat_yaw^T (f_hat - projZ(p_hat))``, from the reference at the current phase:
  p_hat, R_hat_yaw its COM and heading, and f_hat the reference foot position *at the
  foot's next touch-down* (so that with a_s = 0 a swing foot aims at the spot where the
  reference lands it, carried along with the simulated COM). projZ drops the vertical
  component (the paper's projY, y-up). With ``SimConfig.capture_gain`` > 0 the goal moves
  further along the COM's velocity error (:func:`srb_env.sim.substep.capture_shift`).
* Desired landing heading: the reference foot's heading at that touch-down, taken
  relative to the reference SRB heading and applied to the simulated SRB heading
  (``yaw + wrap(yaw_hat_foot - yaw_hat)``). The supplement takes it "directly from the
  reference"; the relative form is the same when the headings agree and keeps the feet
  under a character that has been turned away from the reference's heading.
* Eq. 2-3: the swing foot's x, y and heading follow their targets through the LQR
  mass-particle filter (:class:`srb_env.sim.lqr_filter.LqrParticleFilter`, alpha = 8).
  The heading particle is filtered in world yaw with a wrapped error, which equals the
  supplement's SRB-relative angle (the offset cancels in the error) up to the SRB's own
  yaw change within one step.
* A stance foot stays where it landed (zero velocity) until the reference lifts it off;
  a lifting foot starts filtering from rest at its stance position.
* Contact points: ``c_jk = f_j + R_z(yaw_j) offset_jk`` horizontally, with the reference's
  toe/heel offsets (``ReferenceSRB.contact_offsets_m``), placed on the terrain surface
  (z = h(x, y)); their normals are the terrain's there.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, types

from srb_env.compiled import inner_kernel
from srb_env.sim.lqr_filter import DEFAULT_ALPHA, LqrParticleFilter, filter_step
from srb_env.spatial import wrap_angle, wrap_angle_one
from srb_env.terrain import Surface, Terrain, surface_point

#: Feet per character ([left, right]).
N_FEET = 2


class FeetFilter(NamedTuple):
    """The swing-foot filter of eq. 2-3 as compiled data, fixed for a step length.

    Attributes:
        transition: (2, 2) the closed-loop step Phi of every particle.
        periodic: (3F,) bool, the angle (heading) particles.
    """

    transition: np.ndarray
    periodic: np.ndarray


class FeetState(NamedTuple):
    """The feet as compiled data: live views that kernels update in place.

    Attributes:
        particles: (F, 3, 2) per foot (x, y, heading) x (value, rate), world frame.
        stance: (F,) bool, True while the foot is planted.
    """

    particles: np.ndarray
    stance: np.ndarray


class ContactGeometry(NamedTuple):
    """Where the stance feet touch the ground this step, written by the kernels.

    Attributes:
        points_m: (F*K, 3) contact points on the terrain, world frame (m), foot-major.
        normals: (F*K, 3) terrain unit normals there.
        active: (F*K,) bool, True for the points of stance feet.
    """

    points_m: np.ndarray
    normals: np.ndarray
    active: np.ndarray

    @classmethod
    def empty(cls, n_points: int) -> ContactGeometry:
        """Buffers for ``n_points`` points (all inactive)."""
        return cls(np.zeros((n_points, 3)), np.zeros((n_points, 3)), np.zeros(n_points, bool))


@inner_kernel
def _yaw_rotate_xy(yaw_rad: float, xy: np.ndarray) -> np.ndarray:
    """(F, 2) horizontal vectors rotated by ``yaw_rad`` about z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    out = np.empty((xy.shape[0], 2))
    for j in range(xy.shape[0]):
        out[j, 0] = c * xy[j, 0] - s * xy[j, 1]
        out[j, 1] = s * xy[j, 0] + c * xy[j, 1]
    return out


@inner_kernel
def foot_offset_vector(
    ref_com_pos_m: np.ndarray, ref_yaw_rad: float, ref_landing_pos_m: np.ndarray
) -> np.ndarray:
    """Eq. 4: o = R_hat_yaw^T (f_hat - projZ(p_hat)), (F, 2), reference heading frame, m.

    Args:
        ref_com_pos_m: (3,) reference COM position p_hat, world frame.
        ref_yaw_rad: reference SRB heading (rad about world z).
        ref_landing_pos_m: (F, 3) or (F, 2) reference foot positions f_hat (world frame):
            at the next touch-down for a swing foot.
    """
    delta = np.empty((ref_landing_pos_m.shape[0], 2))
    for j in range(delta.shape[0]):  # (element loops compile faster than array expressions)
        for i in range(2):
            delta[j, i] = ref_landing_pos_m[j, i] - ref_com_pos_m[i]
    return _yaw_rotate_xy(-ref_yaw_rad, delta)


@inner_kernel
def landing_targets(
    com_pos_m: np.ndarray, yaw_rad: float, action_xy_m: np.ndarray, offsets_m: np.ndarray
) -> np.ndarray:
    """Eq. 1: f_check = projZ(p + R_yaw (a_s + o)), (F, 2) world x, y, m.

    Args:
        com_pos_m: (3,) simulated COM position p, world frame.
        yaw_rad: simulated SRB heading (rad).
        action_xy_m: (F, 2) landing offsets a_s in the heading frame (m).
        offsets_m: (F, 2) foot offset vectors o of eq. 4 (m).
    """
    summed = np.empty((action_xy_m.shape[0], 2))
    for j in range(summed.shape[0]):
        for i in range(2):
            summed[j, i] = action_xy_m[j, i] + offsets_m[j, i]
    out = _yaw_rotate_xy(yaw_rad, summed)
    for j in range(out.shape[0]):
        for i in range(2):
            out[j, i] = com_pos_m[i] + out[j, i]
    return out


@inner_kernel
def landing_yaws(yaw_rad: float, ref_yaw_rad: float, ref_landing_yaw_rad: np.ndarray) -> np.ndarray:
    """(F,) desired landing headings: ``yaw + wrap(yaw_hat_foot - yaw_hat)`` (rad)."""
    out = np.empty(len(ref_landing_yaw_rad))
    for j in range(len(out)):
        out[j] = yaw_rad + wrap_angle_one(ref_landing_yaw_rad[j] - ref_yaw_rad)
    return out


@inner_kernel
def swing_goals(
    com_pos_m: np.ndarray,
    yaw_rad: float,
    action_xy_m: np.ndarray,
    ref_com_pos_m: np.ndarray,
    ref_yaw_rad: float,
    ref_landing_pos_m: np.ndarray,
    ref_landing_yaw_rad: np.ndarray,
) -> np.ndarray:
    """(F, 3) each foot's landing goal (x, y world m, heading rad): eq. 4, eq. 1, heading.

    Args:
        com_pos_m, yaw_rad: simulated COM position (3,) and heading (rad).
        action_xy_m: (F, 2) the action's landing offsets a_s (heading frame, m).
        ref_com_pos_m, ref_yaw_rad: reference COM (3,) and heading at the current phase.
        ref_landing_pos_m, ref_landing_yaw_rad: (F, 3) and (F,) reference foot positions
            and headings at each foot's next touch-down.
    """
    offsets = foot_offset_vector(ref_com_pos_m, ref_yaw_rad, ref_landing_pos_m)
    targets = landing_targets(com_pos_m, yaw_rad, action_xy_m, offsets)
    yaws = landing_yaws(yaw_rad, ref_yaw_rad, ref_landing_yaw_rad)
    out = np.empty((len(ref_landing_yaw_rad), 3))
    for j in range(out.shape[0]):
        out[j, 0], out[j, 1], out[j, 2] = targets[j, 0], targets[j, 1], yaws[j]
    return out


@inner_kernel(
    signature=types.Array(types.float64, 3, "C")(
        types.Array(types.float64, 2, "A", readonly=True),
        types.Array(types.float64, 1, "A", readonly=True),
        types.Array(types.float64, 3, "A", readonly=True),
    )
)
def foot_points_xy(
    foot_xy_m: np.ndarray, foot_yaw_rad: np.ndarray, offsets_m: np.ndarray
) -> np.ndarray:
    """(F, K, 2) contact-point ground positions ``f_j + R_z(yaw_j) offset_jk`` (x, y), m.

    Args:
        foot_xy_m: (F, 2) foot positions, world frame (m).
        foot_yaw_rad: (F,) foot headings (rad).
        offsets_m: (F, K, 3) contact-point offsets in each foot's heading frame (m); only
            x, y are used.
    """
    n_feet, n_points = offsets_m.shape[0], offsets_m.shape[1]
    xy = np.empty((n_feet, n_points, 2))
    for j in range(n_feet):
        c, s = math.cos(foot_yaw_rad[j]), math.sin(foot_yaw_rad[j])
        for k in range(n_points):
            ox, oy = offsets_m[j, k, 0], offsets_m[j, k, 1]
            xy[j, k, 0] = foot_xy_m[j, 0] + c * ox - s * oy
            xy[j, k, 1] = foot_xy_m[j, 1] + s * ox + c * oy
    return xy


def contact_points(
    foot_xy_m: np.ndarray, foot_yaw_rad: np.ndarray, offsets_m: np.ndarray, terrain: Terrain
) -> tuple[np.ndarray, np.ndarray]:
    """Contact points on the terrain and the terrain normals there, for one or many frames.

    Args:
        foot_xy_m: (..., F, 2) foot positions, world frame (m).
        foot_yaw_rad: (..., F) foot headings (rad).
        offsets_m: (F, K, 3) contact-point offsets (see :func:`foot_points_xy`).
        terrain: the ground.

    Returns:
        points (..., F*K, 3) in m, z = h(x, y), and unit normals (..., F*K, 3),
        foot-major ([left toe, left heel, right toe, right heel] for K = 2).
    """
    xy = np.asarray(foot_xy_m, dtype=float)
    yaw = np.asarray(foot_yaw_rad, dtype=float)
    lead = xy.shape[:-2]
    n_points = offsets_m.shape[0] * offsets_m.shape[1]
    xy, yaw = xy.reshape(-1, *xy.shape[-2:]), yaw.reshape(-1, yaw.shape[-1])
    points, normals = np.empty((len(xy), n_points, 3)), np.empty((len(xy), n_points, 3))
    for i in range(len(xy)):
        place_contact_points(xy[i], yaw[i], offsets_m, terrain.surface, points[i], normals[i])
    return points.reshape(*lead, n_points, 3), normals.reshape(*lead, n_points, 3)


@njit(cache=True)
def place_contact_points(
    foot_xy_m: np.ndarray,
    foot_yaw_rad: np.ndarray,
    offsets_m: np.ndarray,
    surface: Surface,
    points_m: np.ndarray,
    normals: np.ndarray,
) -> None:
    """The compiled :func:`contact_points` for one frame, written into ``points_m`` and
    ``normals`` (F*K, 3)."""
    xy = foot_points_xy(foot_xy_m, foot_yaw_rad, offsets_m)
    i = 0
    for j in range(xy.shape[0]):
        for k in range(xy.shape[1]):
            x, y = xy[j, k, 0], xy[j, k, 1]
            h, nx, ny, nz = surface_point(surface, x, y)
            points_m[i, 0], points_m[i, 1], points_m[i, 2] = x, y, h
            normals[i, 0], normals[i, 1], normals[i, 2] = nx, ny, nz
            i += 1


def _read_only(view: np.ndarray) -> np.ndarray:
    view.flags.writeable = False
    return view


class FootState:
    """Per-foot position, velocity, heading and stance flag, advanced by eq. 2-3.

    The state is the filter's particles, per foot (x, y, heading) x (value, rate); the
    array attributes below are read-only views of it, and :attr:`record` is what the
    compiled kernels advance in place.

    Args:
        alpha: LQR filter strength, Q_0 = 10^alpha (supplement: 8).
    """

    def __init__(self, alpha: float = DEFAULT_ALPHA):
        self._filter = LqrParticleFilter(np.array([False, False, True] * N_FEET), alpha=alpha)
        # Updated in place, never replaced: the record's views stay valid.
        self.record = FeetState(np.zeros((N_FEET, 3, 2)), np.zeros(N_FEET, dtype=bool))
        particles = self.record.particles
        self._xy_m = _read_only(particles[:, :2, 0])
        self._vel_mps = _read_only(particles[:, :2, 1])
        self._yaw_rad = _read_only(particles[:, 2, 0])
        self._stance = _read_only(self.record.stance.view())

    def filter_record(self, dt_s: float) -> FeetFilter:
        """The filter for steps of ``dt_s`` (s), as ``advance_feet`` takes it."""
        return FeetFilter(self._filter.transition(dt_s), self._filter.periodic)

    @property
    def xy_m(self) -> np.ndarray:
        """(F, 2) foot ground positions, world frame (m)."""
        return self._xy_m

    @property
    def vel_mps(self) -> np.ndarray:
        """(F, 2) foot velocities, world frame (m/s)."""
        return self._vel_mps

    @property
    def yaw_rad(self) -> np.ndarray:
        """(F,) foot headings, wrapped to [-pi, pi) (rad)."""
        return self._yaw_rad

    @property
    def stance(self) -> np.ndarray:
        """(F,) bool, True while the foot is planted."""
        return self._stance

    def reset(self, xy_m: np.ndarray, yaw_rad: np.ndarray, stance: np.ndarray) -> None:
        """Place the feet at rest at ``xy_m`` (F, 2) with headings ``yaw_rad`` (F,)."""
        particles = self.record.particles
        particles[...] = 0.0
        particles[:, :2, 0] = np.reshape(xy_m, (N_FEET, 2))
        particles[:, 2, 0] = wrap_angle(np.reshape(yaw_rad, N_FEET))
        self.record.stance[:] = np.reshape(stance, N_FEET)


@inner_kernel
def advance_feet(feet: FeetState, targets: np.ndarray, feet_filter: FeetFilter) -> None:
    """One step of the feet, in place: swing feet filter (eq. 2-3), stance feet hold still.

    Args:
        feet: the particles (advanced in place) and the scheduled stance flags.
        targets: (F, 3) landing goals (x, y, heading); ignored for stance feet.
        feet_filter: the filter's step and angle flags.
    """
    particles = feet.particles
    n_feet = particles.shape[0]
    moved = filter_step(
        particles.reshape(3 * n_feet, 2),
        targets.reshape(3 * n_feet),
        feet_filter.transition,
        feet_filter.periodic,
    )
    for j in range(n_feet):
        for d in range(3):
            if feet.stance[j]:
                particles[j, d, 1] = 0.0
            else:
                particles[j, d, 0], particles[j, d, 1] = moved[3 * j + d, 0], moved[3 * j + d, 1]
