"""The reference SRB motion at one reference time, fast: what the env reads every QP step.

:func:`srb_env.reference.sample_reference` is vectorised over many times; the env needs
one time per 120 Hz step, where its broadcasting costs more than the simulation step.
:class:`ReferenceTrack` is the same playback for a scalar time (identical values, tested
against ``sample_reference``), with the per-frame rotation increments
``log(R_i^T R_{i+1})`` computed once, plus the touch-down schedule of the feet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from srb_env.reference import ReferenceSRB
from srb_env.spatial import so3_exp_one, so3_log
from srb_env.task.phase import mean_speed_mps, next_touchdown_s, touchdown_times_s


@dataclass(frozen=True)
class ReferenceState:
    """The reference at one reference time tau (world frame, SI units; F = 2 feet).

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
        self._deltas = so3_log(np.einsum("nji,njk->nik", ref.rot[:-1], ref.rot[1:]))
        # The linearly interpolated signals side by side, one lerp per query: COM position
        # (0:3), COM velocity (3:6), angular velocity (6:9), foot positions (9:9+3F) and
        # foot headings (last F).
        n = ref.num_frames
        self._n_feet = n_feet = ref.foot_pos_m.shape[1]
        self._linear = np.concatenate(
            [
                ref.com_pos_m,
                ref.com_vel_mps,
                ref.ang_vel_radps,
                ref.foot_pos_m.reshape(n, 3 * n_feet),
                ref.foot_yaw_rad,
            ],
            axis=1,
        )

    def _locate(self, tau_s: float) -> tuple[int, float, float, float]:
        """(i0, w, cycle, local time) as ``sample_reference`` computes them."""
        period = self.period_s
        if self.ref.loop:
            cycle = math.floor(tau_s / period)
            local = tau_s - cycle * period
        else:
            cycle, local = 0, min(max(tau_s, 0.0), period)
        u = local / self.ref.dt_s
        i0 = min(math.floor(u), self.ref.num_frames - 2)
        return i0, u - i0, float(cycle), local

    def at(self, tau_s: float) -> ReferenceState:
        """The reference at reference time ``tau_s`` (any real for a loop)."""
        ref = self.ref
        i0, w, cycle, local = self._locate(tau_s)
        row = (1 - w) * self._linear[i0] + w * self._linear[i0 + 1]
        shift = cycle * ref.cycle_offset_m
        feet_end = 9 + 3 * self._n_feet
        return ReferenceState(
            time_s=tau_s,
            phase_rad=2 * math.pi * local / self.period_s % (2 * math.pi),
            com_pos_m=row[0:3] + shift,
            com_vel_mps=row[3:6],
            rot=ref.rot[i0] @ so3_exp_one(w * self._deltas[i0]),
            ang_vel_radps=row[6:9],
            contact=ref.contact[i0 + 1 if w > 1 - 1e-9 else i0],
            foot_pos_m=row[9:feet_end].reshape(self._n_feet, 3) + shift,
            foot_yaw_rad=row[feet_end:],
        )

    def next_touchdowns_s(self, tau_s: float) -> np.ndarray:
        """(F,) each foot's first touch-down time >= ``tau_s`` (inf: none ahead)."""
        return np.array(
            [next_touchdown_s(td, tau_s, self.period_s, self.ref.loop) for td in self.touchdowns_s]
        )

    def landing(self, touchdowns_s: np.ndarray, tau_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Each foot's reference position (F, 3) and heading (F,) at its next touch-down.

        Args:
            touchdowns_s: (F,) from :meth:`next_touchdowns_s`; an infinite entry (no
                touch-down ahead) is read at ``tau_s`` instead.
            tau_s: the current reference time.
        """
        ref = self.ref
        pos = np.empty((len(touchdowns_s), 3))
        yaw = np.empty(len(touchdowns_s))
        for j, t in enumerate(touchdowns_s):
            i0, w, cycle, _ = self._locate(t if math.isfinite(t) else tau_s)
            pos[j] = (
                (1 - w) * ref.foot_pos_m[i0, j]
                + w * ref.foot_pos_m[i0 + 1, j]
                + cycle * ref.cycle_offset_m
            )
            yaw[j] = (1 - w) * ref.foot_yaw_rad[i0, j] + w * ref.foot_yaw_rad[i0 + 1, j]
        return pos, yaw
