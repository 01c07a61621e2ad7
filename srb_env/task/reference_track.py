"""The reference SRB motion at one reference time, fast: what the env reads every QP step.

:class:`ReferenceTrack` plays the reference for one scalar time with the same compiled
kernel as :func:`srb_env.reference.sample_reference` (``playback.sample_track``), plus the
touch-down schedule of the feet and their landing states.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.reference import ReferenceSRB
from srb_env.reference.playback import locate, playback_table, sample_track
from srb_env.task.phase import mean_speed_mps, next_touchdown_s, touchdown_times_s


class ReferenceState(NamedTuple):
    """The reference at one reference time tau (world frame, SI units; F = 2 feet); a
    named tuple, cheap to build once per env step.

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
        return math.atan2(self.rot[1, 0], self.rot[0, 0])


class ReferenceTrack:
    """Scalar-time playback of a reference SRB motion and its touch-down schedule.

    Args:
        ref: the reference motion.

    Attributes:
        ref: the reference.
        period_s: its period (duration) T.
        mean_speed_mps: v_bar of eq. 5.
        touchdowns_s: per foot, the touch-down times within one clip.
    """

    def __init__(self, ref: ReferenceSRB):
        self.ref = ref
        self.period_s = ref.duration_s
        self.mean_speed_mps = mean_speed_mps(ref)
        self.touchdowns_s = touchdown_times_s(ref)
        # The last next_touchdowns_s answer, valid for tau in [low, high) (none yet).
        self._next_touchdowns = (math.inf, -math.inf, np.zeros(0))
        self._table = playback_table(ref)

    @property
    def arrays(self) -> tuple:
        """The playback's data as compiled kernels take it (``substep_inputs``): frame time,
        period, loop flag, packed lerped signals (T, 9 + 4F), orientations (T, 3, 3),
        rotation increments (T - 1, 3), cycle offset (3,), contact flags (T, F), feet
        (T, F, 3) and foot headings (T, F)."""
        ref = self.ref
        table = self._table
        return (
            *table[:-1],  # all but n_feet, which the kernels read off the feet's arrays
            ref.contact,
            ref.foot_pos_m,
            ref.foot_yaw_rad,
        )

    def at(self, tau_s: float) -> ReferenceState:
        """The reference at reference time ``tau_s`` (any real for a loop)."""
        row, rot, frame, phase = sample_track(float(tau_s), *self._table)
        n_feet = self._table.n_feet
        feet_end = 9 + 3 * n_feet
        return ReferenceState(
            time_s=tau_s,
            phase_rad=phase,
            com_pos_m=row[0:3],
            com_vel_mps=row[3:6],
            rot=rot,
            ang_vel_radps=row[6:9],
            contact=self.ref.contact[frame],
            foot_pos_m=row[9:feet_end].reshape(n_feet, 3),
            foot_yaw_rad=row[feet_end:],
        )

    def next_touchdowns_s(self, tau_s: float) -> np.ndarray:
        """(F,) each foot's first touch-down time >= ``tau_s`` (inf: none ahead); read-only.

        The answer for tau_0 holds for every tau in [tau_0, min of the answer) (no foot
        touches down in between), so the last one is reused there: the env asks at
        every QP step and the times change only a few times per cycle. Each time is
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
        ref = self.ref
        return landing_states(
            np.asarray(touchdowns_s, dtype=float),
            float(tau_s),
            ref.dt_s,
            self.period_s,
            ref.loop,
            ref.foot_pos_m,
            ref.foot_yaw_rad,
            ref.cycle_offset_m,
        )


@njit(cache=True)
def landing_states(
    touchdowns_s: np.ndarray,
    tau_s: float,
    dt_s: float,
    period_s: float,
    loop: bool,
    foot_pos_m: np.ndarray,
    foot_yaw_rad: np.ndarray,
    cycle_offset_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Each foot's reference position (F, 3) and heading (F,) at its touch-down time.

    Args:
        touchdowns_s: (F,) touch-down times; an infinite entry is read at ``tau_s``.
        tau_s: the current reference time (s).
        dt_s, period_s, loop: the clip's frame time, period and whether it loops.
        foot_pos_m, foot_yaw_rad: (T, F, 3) and (T, F) the reference feet.
        cycle_offset_m: (3,) displacement of one cycle.
    """
    n_feet = len(touchdowns_s)
    pos = np.empty((n_feet, 3))
    yaw = np.empty(n_feet)
    for j in range(n_feet):
        t = touchdowns_s[j] if math.isfinite(touchdowns_s[j]) else tau_s
        i0, w, cycle, _ = locate(t, dt_s, period_s, loop, foot_pos_m.shape[0])
        for i in range(3):
            pos[j, i] = (
                (1 - w) * foot_pos_m[i0, j, i]
                + w * foot_pos_m[i0 + 1, j, i]
                + cycle * cycle_offset_m[i]
            )
        yaw[j] = (1 - w) * foot_yaw_rad[i0, j] + w * foot_yaw_rad[i0 + 1, j]
    return pos, yaw
