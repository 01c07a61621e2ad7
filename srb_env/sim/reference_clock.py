"""The reference SRB motion at the simulation's reference time tau, and its touch-downs.

:class:`ReferenceClock` reads the reference at one scalar time with the compiled playback
(:func:`srb_env.reference.playback.sample_track`, the one the rest of the project uses
through :func:`srb_env.reference.sample_reference`), plus each foot's next touch-down and
its landing state there (the targets of eq. 1 and 4).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import inner_kernel
from srb_env.reference import ReferenceSRB
from srb_env.reference.playback import (
    PlaybackTable,
    cycle_transform,
    locate,
    playback_table,
    sample_track,
)
from srb_env.reference.schedule import mean_speed_mps, next_touchdown_s, touchdown_times_s
from srb_env.spatial import heading_rad


class ReferenceState(NamedTuple):
    """The reference at one reference time tau (world frame, SI units; F = 2 feet); a
    named tuple, cheap to build once per env step and readable by compiled kernels.

    Attributes:
        time_s: tau.
        phase_rad: psi in [0, 2 pi).
        com_pos_m, com_vel_mps: (3,) COM position (on z = 0 ground) and velocity.
        rot: (3, 3) SRB orientation.
        ang_vel_radps: (3,) angular velocity.
        contact: (F,) contact flags.
        foot_pos_m: (F, 3) foot ground positions.
        foot_yaw_rad: (F,) foot headings.
    """

    time_s: float
    phase_rad: float
    com_pos_m: np.ndarray
    com_vel_mps: np.ndarray
    rot: np.ndarray
    ang_vel_radps: np.ndarray
    contact: np.ndarray
    foot_pos_m: np.ndarray
    foot_yaw_rad: np.ndarray

    @property
    def yaw_rad(self) -> float:
        """Heading of the SRB body x axis about world z (rad)."""
        return heading_rad(self.rot)


class Anchor(NamedTuple):
    """A rigid motion of the reference about world z: rotate by yaw, then shift (x, y).

    With ``reference_anchor="root"`` the simulation re-anchors the reference every policy
    step onto the simulated SRB (docs/environment.md); otherwise it is :data:`NO_ANCHOR`.

    Attributes:
        cos_yaw, sin_yaw: the rotation about world z.
        shift_xy_m: (2,) the horizontal shift after the rotation (m).
    """

    cos_yaw: float
    sin_yaw: float
    shift_xy_m: np.ndarray

    @classmethod
    def of(cls, yaw_rad: float, shift_xy_m: np.ndarray) -> Anchor:
        return cls(math.cos(yaw_rad), math.sin(yaw_rad), np.asarray(shift_xy_m, dtype=float))


#: The identity anchor: the reference where the clip puts it.
NO_ANCHOR = Anchor(1.0, 0.0, np.zeros(2))


@inner_kernel
def anchor_point(anchor: Anchor, point_m: np.ndarray) -> np.ndarray:
    """(3,) a world point of the reference moved by ``anchor`` (z unchanged)."""
    c, s = anchor.cos_yaw, anchor.sin_yaw
    out = point_m.copy()
    out[0] = c * point_m[0] - s * point_m[1] + anchor.shift_xy_m[0]
    out[1] = s * point_m[0] + c * point_m[1] + anchor.shift_xy_m[1]
    return out


@inner_kernel
def anchor_vector(anchor: Anchor, vector: np.ndarray) -> np.ndarray:
    """(3,) a world vector of the reference (a velocity) rotated by ``anchor``."""
    c, s = anchor.cos_yaw, anchor.sin_yaw
    out = vector.copy()
    out[0] = c * vector[0] - s * vector[1]
    out[1] = s * vector[0] + c * vector[1]
    return out


@inner_kernel
def anchor_rotation(anchor: Anchor, rotation: np.ndarray) -> np.ndarray:
    """(3, 3) a reference orientation rotated by ``anchor``'s yaw (left product)."""
    c, s = anchor.cos_yaw, anchor.sin_yaw
    out = rotation.copy()
    for j in range(3):
        out[0, j] = c * rotation[0, j] - s * rotation[1, j]
        out[1, j] = s * rotation[0, j] + c * rotation[1, j]
    return out


@inner_kernel
def anchor_yaw(anchor: Anchor, yaw_rad: float) -> float:
    """A heading (rad about world z) of the reference turned by ``anchor``'s yaw."""
    return yaw_rad + math.atan2(anchor.sin_yaw, anchor.cos_yaw)


@njit(cache=True)
def anchored_reference(tau_s: float, table: PlaybackTable, anchor: Anchor) -> ReferenceState:
    """The reference at ``tau_s`` moved by ``anchor`` (every position, orientation,
    velocity and foot)."""
    now = reference_at(tau_s, table)
    n_feet = now.foot_yaw_rad.shape[0]
    feet = np.empty((n_feet, 3))
    yaws = np.empty(n_feet)
    for j in range(n_feet):
        foot = anchor_point(anchor, now.foot_pos_m[j])
        for i in range(3):  # (element loops compile faster than slices)
            feet[j, i] = foot[i]
        yaws[j] = anchor_yaw(anchor, now.foot_yaw_rad[j])
    return ReferenceState(
        now.time_s,
        now.phase_rad,
        anchor_point(anchor, now.com_pos_m),
        anchor_vector(anchor, now.com_vel_mps),
        anchor_rotation(anchor, now.rot),
        anchor_vector(anchor, now.ang_vel_radps),
        now.contact,
        feet,
        yaws,
    )


@njit(cache=True)
def reference_at(tau_s: float, table: PlaybackTable) -> ReferenceState:
    """The reference at reference time ``tau_s`` (any real for a loop)."""
    row, rot, frame, phase = sample_track(tau_s, table)
    n_feet = table.foot_yaw_rad.shape[1]
    feet_end = 9 + 3 * n_feet
    return ReferenceState(
        tau_s,
        phase,
        row[0:3],
        row[3:6],
        rot,
        row[6:9],
        table.contact[frame],
        row[9:feet_end].reshape(n_feet, 3),
        row[feet_end:],
    )


class ReferenceClock:
    """Scalar-time playback of a reference SRB motion and its touch-down schedule.

    Args:
        ref: the reference motion.

    Attributes:
        ref: the reference.
        table: its playback table (the record the compiled kernels read).
        period_s: its period (duration) T.
        mean_speed_mps: v_bar of eq. 5.
        touchdowns_s: per foot, the touch-down times within one clip.
    """

    def __init__(self, ref: ReferenceSRB):
        self.ref = ref
        self.table = playback_table(ref)
        self.period_s = ref.duration_s
        self.mean_speed_mps = mean_speed_mps(ref)
        self.touchdowns_s = touchdown_times_s(ref)
        # The last next_touchdowns_s answer, valid for tau in [low, high) (none yet).
        self._next_touchdowns = (math.inf, -math.inf, np.zeros(0))

    def at(self, tau_s: float) -> ReferenceState:
        """The reference at reference time ``tau_s`` (any real for a loop)."""
        return reference_at(float(tau_s), self.table)

    def state_template(self) -> ReferenceState:
        """A :class:`ReferenceState` of exactly the types :meth:`at` returns (zeros, and
        frame 0's read-only contact row), built without running ``reference_at``: kernels
        bound against it (:func:`srb_env.compiled.specialise`) leave the reference's own
        kernels uncompiled, which the start-up compile's two processes would otherwise
        both compile (:mod:`srb_env.kernel_warmup`)."""
        n_feet = self.table.foot_yaw_rad.shape[1]
        zeros3 = np.zeros(3)
        return ReferenceState(
            0.0,
            0.0,
            zeros3,
            zeros3,
            np.zeros((3, 3)),
            zeros3,
            self.table.contact[0],
            np.zeros((n_feet, 3)),
            np.zeros(n_feet),
        )

    def next_touchdowns_s(self, tau_s: float) -> np.ndarray:
        """(F,) each foot's first touch-down time >= ``tau_s`` (inf: none ahead); read-only.

        The answer for tau_0 holds for every tau in [tau_0, min of the answer) (no foot
        touches down in between), so the last one is reused there: the simulation asks
        at every QP step and the times change only a few times per cycle. Each time is
        computed from its cycle index and touch-down (:func:`next_touchdown_s`), so a
        reused answer is the one a fresh call gives.
        """
        low, high, times = self._next_touchdowns
        if not (low <= tau_s < high):
            times = np.array(
                [
                    next_touchdown_s(td, tau_s, self.period_s, self.ref.loop)
                    for td in self.touchdowns_s
                ]
            )
            times.flags.writeable = False
            self._next_touchdowns = (tau_s, float(times.min()), times)
        return times

    def landing(self, touchdowns_s: np.ndarray, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Each foot's reference position (F, 3) and heading (F,) at its next touch-down.

        Args:
            touchdowns_s: (F,) from :meth:`next_touchdowns_s`; an infinite entry (no
                touch-down ahead) is read at ``tau_s`` instead.
            tau_s: the current reference time.
        """
        return landing_states(np.asarray(touchdowns_s, dtype=float), float(tau_s), self.table)


@inner_kernel
def landing_states(
    touchdowns_s: np.ndarray, tau_s: float, table: PlaybackTable
) -> tuple[np.ndarray, np.ndarray]:
    """Each foot's reference position (F, 3) and heading (F,) at its touch-down time.

    Args:
        touchdowns_s: (F,) touch-down times; an infinite entry is read at ``tau_s``.
        tau_s: the current reference time (s).
        table: the reference.
    """
    foot_pos_m, foot_yaw_rad = table.foot_pos_m, table.foot_yaw_rad
    n_feet = len(touchdowns_s)
    pos = np.empty((n_feet, 3))
    yaw = np.empty(n_feet)
    for j in range(n_feet):
        t = touchdowns_s[j] if math.isfinite(touchdowns_s[j]) else tau_s
        i0, w, cycle, _ = locate(t, table.dt_s, table.period_s, table.loop, foot_pos_m.shape[0])
        for i in range(3):
            pos[j, i] = (1 - w) * foot_pos_m[i0, j, i] + w * foot_pos_m[i0 + 1, j, i]
        yaw[j] = (1 - w) * foot_yaw_rad[i0, j] + w * foot_yaw_rad[i0 + 1, j]
        # Cycle k of a loop: moved by the cycle's rigid motion (along a turning clip's arc).
        c, s, dx, dy, turn = cycle_transform(cycle, table.cycle_yaw_rad, table.cycle_offset_m)
        x, y = pos[j, 0], pos[j, 1]
        pos[j, 0], pos[j, 1] = c * x - s * y + dx, s * x + c * y + dy
        yaw[j] += turn
    return pos, yaw
