"""The full-body reference clip played at any reference time, with its loop seam blended.

The reference SRB (``srb_env.reference``) is periodic, but the clip's full-body frames
are kept as recorded, and a looping clip's last frame differs from its first one
(advanced by a cycle) by a pose residual r = difference(q_last, q_first + cycle):
0.49 rad at the DeepMimic walk's right shoulder. Played across cycles, the pose would
jump at the wrap. Here the residual is split at the seam: over the last ``w`` frames
the pose moves by up to +r/2, over the first ``w`` by up to -r/2 (ramps on the
configuration's Lie group, ``pin.integrate``), so both sides meet at the geodesic
midpoint of the two seam poses; the blended frames are kept within the clip's joint
limits (``mmik.limits``: the ramps would otherwise take a nearly straight knee past
straight). Velocities are taken by differences of these poses
where needed (``mmik.deltas``, ``mmik.targets``), so they include the ramps. Heights
are shifted by the reference's ground under the body (``ReferenceSRB.ground_height_m``,
per frame) so that the poses stand on z = 0 like the SRB, and cycle k is moved by the
k-th power of the cycle's rigid motion (``ReferenceSRB.cycle_yaw_rad`` and
``cycle_offset_m``, ``srb_env.reference.playback.cycle_transform``): a turning clip's
body walks along its arc, and its seam residual is the pose's, not the turn.

Open clips are not blended and hold their first and last frames outside [0, T].
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from mmik.limits import limits_from_clip, project
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB
from srb_env.reference.playback import cycle_transform, locate_many

#: Seam blending window, seconds on each side of the wrap.
DEFAULT_SEAM_BLEND_S = 0.25


def move_roots(
    q: np.ndarray, cycles: np.ndarray, yaw_rad: float, shift_m: np.ndarray
) -> np.ndarray:
    """(N, nq) free-flyer configurations ``q`` moved by ``cycles`` (N,) cycles of the rigid
    motion x -> Rz(yaw) x + shift: root position turned and shifted, root orientation turned."""
    out = np.array(q, dtype=float)
    for n, k in enumerate(np.asarray(cycles, dtype=float)):
        if k == 0.0:
            continue
        c, s, dx, dy, turn = cycle_transform(float(k), float(yaw_rad), shift_m)
        x, y = out[n, 0], out[n, 1]
        out[n, 0], out[n, 1] = c * x - s * y + dx, s * x + c * y + dy
        qx, qy, qz, qw = out[n, 3:7]
        hs, hc = np.sin(0.5 * turn), np.cos(0.5 * turn)  # (0, 0, hs, hc) times the root's
        out[n, 3:7] = (hc * qx - hs * qy, hc * qy + hs * qx, hc * qz + hs * qw, hc * qw - hs * qz)
    return out


def blend_seam(
    model: pin.Model, q: np.ndarray, cycle: tuple[float, np.ndarray], frames: int
) -> np.ndarray:
    """Loop frames ``q`` (T, nq) with the seam residual split (module docstring).

    Args:
        model: the character's model.
        q: one cycle of configurations, frame T-1 meant to repeat frame 0 one cycle on.
        cycle: the cycle's rigid motion: its yaw (rad) and (3,) translation.
        frames: blend window w in frames on each side (1 <= w <= (T - 1) / 2).

    Returns:
        A blended copy q' with q'[T-1] = q'[0] advanced by the cycle.
    """
    n = len(q)
    first_shifted = move_roots(q[:1], np.ones(1), *cycle)[0]
    residual = pin.difference(model, q[-1], first_shifted)  # (nv,), tangent at q[-1]
    out = q.copy()
    for i in range(frames + 1):
        share = 0.5 * (frames - i) / frames  # 1/2 at the seam, 0 at the window's edge
        out[i] = pin.integrate(model, q[i], -share * residual)
        out[n - 1 - i] = pin.integrate(model, q[n - 1 - i], share * residual)
    return out


class FullBodyReference:
    """Full-body reference poses at reference times (state: the blended frames).

    Args:
        motion: the clip; ``ref`` its reference SRB.
        seam_blend_s: blend window at a loop's seam, seconds per side.
    """

    def __init__(
        self, motion: Motion, ref: ReferenceSRB, seam_blend_s: float = DEFAULT_SEAM_BLEND_S
    ) -> None:
        self.model = motion.character.model
        self.dt_s = motion.dt_s
        self.loop = motion.loop
        self.period_s = motion.duration_s
        self.cycle = (float(ref.cycle_yaw_rad), np.asarray(ref.cycle_offset_m, dtype=float))
        q = motion.q.copy()
        q[:, 2] -= ref.ground_height_m
        if motion.loop:
            frames = int(np.clip(round(seam_blend_s / motion.dt_s), 1, (len(q) - 1) // 2))
            q = blend_seam(self.model, q, self.cycle, frames)
            limits = limits_from_clip(self.model, motion.q)
            q = np.array([project(limits, x) for x in q])
        #: (T, nq) the clip's frames on z = 0, seam blended.
        self.frames_q = q

    def poses(self, tau_s: np.ndarray) -> np.ndarray:
        """(N, nq) configurations at reference times ``tau_s`` (N,), interpolated on the group."""
        tau = np.atleast_1d(np.asarray(tau_s, dtype=float))
        i0, w, cycle = locate_many(tau, self.dt_s, self.period_s, self.loop, len(self.frames_q))
        out = np.empty((len(tau), self.model.nq))
        for n in range(len(tau)):
            out[n] = pin.interpolate(
                self.model, self.frames_q[i0[n]], self.frames_q[i0[n] + 1], float(w[n])
            )
        return move_roots(out, cycle, *self.cycle)
