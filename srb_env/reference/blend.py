"""Blending two reference SRB motions aligned by phase: the transition between controllers.

A transition from controller A (clip A, period T_A) to controller B (clip B, period T_B)
starts at A's reference time tau_A0 and lasts ``blend_s`` seconds of reference time u
(wall time at phase rate 1). Both clips share one phase phi, in cycles: B starts at
tau_B0 = frac(tau_A0 / T_A) T_B, the same point of its own cycle, and phi advances at the
blended rate ``dphi/du = (1 - w) / T_A + w / T_B``; each clip is read at its own time
tau_X = tau_X0 + (phi - phi_0) T_X. The weight w(u) rises from 0 to 1 over the blend as a
smoothstep (3 x^2 - 2 x^3, x = u / blend_s), so the blended reference has no kink at
either end.

* Positions, velocities and foot positions are interpolated linearly, orientations by
  slerp ``R_A exp(w log(R_A^T R_B))``, foot headings along the shorter arc. Clip B is
  first placed (:class:`Placement`: a turn about world z and a horizontal shift) so that
  its SRB at tau_B0 lies on A's at tau_A0.
* Contacts (supplement, "Foot touch down / off time in the blending experiments"): per
  foot the remaining time to touch-down and to touch-off of each clip are signed
  (:func:`signed_contact_times_s`: positive while the event lies ahead in the current
  swing or stance, minus the time since it when it has passed), interpolated with w,
  and the blended foot touches down (lifts off) where the interpolated time to
  touch-down (touch-off) crosses 0 from above (:func:`blended_contact`).

:func:`transition_reference` samples the blended motion into a :class:`ReferenceSRB`
(an open clip) that the simulation plays like any clip
(:meth:`srb_env.sim.simulation.Simulation.play`); the kernels are unchanged.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from srb_env.reference.playback import ReferenceSample, sample_reference
from srb_env.reference.srb_reference import ReferenceSRB
from srb_env.spatial import so3_exp, so3_log, wrap_angle, yaw_matrix, yaw_of

#: Frame time of the sampled transition clip (s): a quarter of the simulation's 120 Hz step.
TRANSITION_FRAME_S = 1.0 / 240.0
#: Pure-A reference time kept before the blend in the transition clip (s): the "root"
#: anchor reads the reference two clip frames back.
TRANSITION_LEAD_S = 0.1


def smoothstep(x: np.ndarray | float) -> np.ndarray:
    """3 x^2 - 2 x^3 of ``x`` clipped to [0, 1]: 0 and 1 exactly at and beyond the ends."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def aligned_start_s(clip_time_a_s: float, period_a_s: float, period_b_s: float) -> float:
    """tau_B0: clip B's time at the phase of clip A at ``clip_time_a_s`` (first cycle)."""
    phase = clip_time_a_s / period_a_s
    return (phase - math.floor(phase)) * period_b_s


@dataclass(frozen=True)
class Transition:
    """The timing of one blend from clip A into clip B (module docstring).

    Attributes:
        period_a_s, period_b_s: T_A, T_B (s), > 0.
        start_a_s: tau_A0, clip A's time where the blend starts (s).
        start_b_s: tau_B0, clip B's time there (s), :func:`aligned_start_s`.
        blend_s: the blend's length in reference time u (s), >= 0 (0: a switch).

    Raises:
        ValueError: a non-positive period or a negative or non-finite blend.
    """

    period_a_s: float
    period_b_s: float
    start_a_s: float
    start_b_s: float
    blend_s: float

    def __post_init__(self) -> None:
        if not (self.period_a_s > 0 and self.period_b_s > 0):
            raise ValueError(f"periods must be > 0, got {self.period_a_s}, {self.period_b_s}")
        if not (math.isfinite(self.blend_s) and self.blend_s >= 0):
            raise ValueError(f"blend_s must be finite and >= 0, got {self.blend_s}")

    def weight(self, u_s: np.ndarray | float) -> np.ndarray:
        """w(u) in [0, 1]: 0 before the blend, 1 after it."""
        u = np.asarray(u_s, dtype=float)
        if self.blend_s == 0:
            return (u >= 0).astype(float)
        return smoothstep(u / self.blend_s)

    def cycles(self, u_s: np.ndarray | float) -> np.ndarray:
        """phi(u) - phi_0 (cycles): the integral of (1 - w) / T_A + w / T_B from 0 to u."""
        u = np.asarray(u_s, dtype=float)
        rate_a, rate_b, d = 1.0 / self.period_a_s, 1.0 / self.period_b_s, self.blend_s
        if d == 0:
            return np.where(u < 0, rate_a * u, rate_b * u)
        x = np.clip(u / d, 0.0, 1.0)
        # the integral of the smoothstep over [0, x] is x^3 - x^4 / 2 (times d)
        blended = rate_a * np.minimum(u, d) + (rate_b - rate_a) * d * (x**3 - 0.5 * x**4)
        return np.where(u < 0, rate_a * u, blended + rate_b * np.maximum(u - d, 0.0))

    def clip_times_s(self, u_s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(tau_A(u), tau_B(u)): each clip's time at the shared phase."""
        cycles = self.cycles(u_s)
        return self.start_a_s + cycles * self.period_a_s, self.start_b_s + cycles * self.period_b_s


@dataclass(frozen=True)
class Placement:
    """A rigid motion of a clip about world z: turn by ``yaw_rad``, then shift by
    ``shift_xy_m`` (m)."""

    yaw_rad: float
    shift_xy_m: tuple[float, float]

    @classmethod
    def aligning(
        cls, ref_a: ReferenceSRB, time_a_s: float, ref_b: ReferenceSRB, time_b_s: float
    ) -> Placement:
        """The placement of ``ref_b`` that puts its SRB at ``time_b_s`` on ``ref_a``'s at
        ``time_a_s``: same heading, same horizontal COM position."""
        a, b = sample_reference(ref_a, time_a_s), sample_reference(ref_b, time_b_s)
        yaw = float(yaw_of(a.rot[0]) - yaw_of(b.rot[0]))
        turned = yaw_matrix(yaw)[:2, :2] @ b.com_pos_m[0, :2]
        shift = a.com_pos_m[0, :2] - turned
        return cls(yaw, (float(shift[0]), float(shift[1])))


def place_reference(ref: ReferenceSRB, placement: Placement) -> ReferenceSRB:
    """A copy of ``ref`` moved by ``placement`` (positions, orientations, velocities,
    feet, contact points and the cycle's displacement; body-frame inertia unchanged)."""
    turn = yaw_matrix(placement.yaw_rad)
    shift = np.array([*placement.shift_xy_m, 0.0])

    def point(p: np.ndarray) -> np.ndarray:
        return p @ turn.T + shift

    fields = dict(ref.__dict__)
    fields.update(
        key=_key("placed", ref.key, placement.yaw_rad, *placement.shift_xy_m),
        com_pos_m=point(ref.com_pos_m),
        com_vel_mps=ref.com_vel_mps @ turn.T,
        rot=turn @ ref.rot,
        ang_vel_radps=ref.ang_vel_radps @ turn.T,
        foot_pos_m=point(ref.foot_pos_m),
        foot_yaw_rad=ref.foot_yaw_rad + placement.yaw_rad,
        contact_points_m=point(ref.contact_points_m),
        cycle_offset_m=turn @ ref.cycle_offset_m,
    )
    return ReferenceSRB(**fields)


def _key(*parts: object) -> str:
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def signed_contact_times_s(ref: ReferenceSRB, time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed remaining times to touch-down and to touch-off per foot (s).

    In stance the time to touch-off is positive (what is left of the stance) and the time
    to touch-down is minus the time since it; in swing the other way round. A foot that
    never touches down has (+T, -T), one always in stance (-T, +T), T the clip's duration.
    A stance lasts from its touch-down to (not including) its touch-off, as the clip's
    contact flags.

    Args:
        ref: the clip (a loop, or an open clip read within [0, T]).
        time_s: (N,) reference times.

    Returns:
        (N, F) to touch-down, (N, F) to touch-off.
    """
    tau = np.atleast_1d(np.asarray(time_s, dtype=float))
    period = ref.duration_s
    n_feet = ref.contact.shape[1]
    down = np.empty((len(tau), n_feet))
    off = np.empty((len(tau), n_feet))
    for j, intervals in enumerate(ref.intervals()):
        if len(intervals) == 0:
            down[:, j], off[:, j] = period, -period
            continue
        if ref.loop and np.isclose(intervals[:, 1] - intervals[:, 0], period).all():
            down[:, j], off[:, j] = -period, period
            continue
        down[:, j], off[:, j] = _signed_times(intervals, tau, period if ref.loop else 0.0)
    return down, off


def _signed_times(
    intervals: np.ndarray, tau: np.ndarray, period_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One foot's signed times at (N,) ``tau`` from its (M, 2) [touch-down, touch-off]
    intervals, repeated every ``period_s`` (0: an open clip)."""
    if period_s > 0:
        cycles = np.floor(tau / period_s)
        base = np.stack([cycles - 1, cycles, cycles + 1], axis=1)[:, :, None] * period_s
        starts = (intervals[None, None, :, 0] + base).reshape(len(tau), -1)
        stops = (intervals[None, None, :, 1] + base).reshape(len(tau), -1)
    else:
        starts = np.broadcast_to(intervals[:, 0], (len(tau), len(intervals)))
        stops = np.broadcast_to(intervals[:, 1], (len(tau), len(intervals)))
    t = tau[:, None]
    stance = ((starts <= t) & (t < stops)).any(axis=1)
    inf = np.inf
    last_down = np.where(starts <= t, starts, -inf).max(axis=1)
    next_down = np.where(starts > t, starts, inf).min(axis=1)
    last_off = np.where(stops <= t, stops, -inf).max(axis=1)
    next_off = np.where(stops > t, stops, inf).min(axis=1)
    down = np.where(stance, last_down, next_down) - tau
    off = np.where(stance, next_off, last_off) - tau
    # open clips: no event on one side of the clip's ends; a finite stand-in keeps the
    # interpolation finite (the foot's state does not change there)
    down = np.where(np.isfinite(down), down, np.where(stance, -1.0, 1.0))
    off = np.where(np.isfinite(off), off, np.where(stance, 1.0, -1.0))
    return down, off


def blended_contact(initial: np.ndarray, down_s: np.ndarray, off_s: np.ndarray) -> np.ndarray:
    """Contact flags of the blended motion from its interpolated signed times.

    A swing foot touches down at the first sample where the time to touch-down has
    crossed 0 from above (> 0 at the previous sample, <= 0 now); a stance foot lifts off
    where the time to touch-off has. Jumps of the signed times (a clip's own events
    reset them upwards) never cause a change.

    Args:
        initial: (F,) the flags at the first sample.
        down_s, off_s: (N, F) interpolated signed times to touch-down and touch-off.

    Returns:
        (N, F) flags, ``initial`` in row 0.
    """
    out = np.empty(down_s.shape, dtype=bool)
    out[0] = initial
    for k in range(1, len(down_s)):
        landed = (down_s[k - 1] > 0) & (down_s[k] <= 0)
        lifted = (off_s[k - 1] > 0) & (off_s[k] <= 0)
        out[k] = np.where(out[k - 1], ~lifted, landed)
    return out


def blend_samples(
    a: ReferenceSample, b: ReferenceSample, weight: np.ndarray
) -> dict[str, np.ndarray]:
    """The interpolation of two (N,) reference samples with (N,) weights (0: ``a``
    exactly, 1: ``b`` exactly): COM position, velocities, orientation (slerp), feet.

    Returns:
        ``com_pos_m``, ``com_vel_mps``, ``rot``, ``ang_vel_radps``, ``foot_pos_m``,
        ``foot_yaw_rad`` arrays shaped as the samples'.
    """
    w = np.asarray(weight, dtype=float)

    def lerp(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        ww = w.reshape(-1, *([1] * (x.ndim - 1)))
        return np.where(ww <= 0, x, np.where(ww >= 1, y, (1 - ww) * x + ww * y))

    turn = so3_exp(w[:, None] * so3_log(np.einsum("nji,njk->nik", a.rot, b.rot)))
    rot = np.where(
        (w <= 0)[:, None, None], a.rot, np.where((w >= 1)[:, None, None], b.rot, a.rot @ turn)
    )
    yaw_b = a.foot_yaw_rad + wrap_angle(b.foot_yaw_rad - a.foot_yaw_rad)
    return {
        "com_pos_m": lerp(a.com_pos_m, b.com_pos_m),
        "com_vel_mps": lerp(a.com_vel_mps, b.com_vel_mps),
        "rot": rot,
        "ang_vel_radps": lerp(a.ang_vel_radps, b.ang_vel_radps),
        "foot_pos_m": lerp(a.foot_pos_m, b.foot_pos_m),
        "foot_yaw_rad": np.where((w >= 1)[:, None], b.foot_yaw_rad, lerp(a.foot_yaw_rad, yaw_b)),
    }


def transition_reference(
    ref_a: ReferenceSRB,
    ref_b: ReferenceSRB,
    transition: Transition,
    frame_s: float = TRANSITION_FRAME_S,
    lead_s: float = TRANSITION_LEAD_S,
) -> ReferenceSRB:
    """The blended motion from ``ref_a`` into ``ref_b`` (already placed, :class:`Placement`)
    as an open clip whose time t is u + ``lead_s``.

    It holds ``lead_s`` of pure A before the blend, the blend, and one cycle of B plus
    ``lead_s`` after it, so that the blended contacts can fall in step with B's own
    (:func:`blended_contact`) before B's clip takes over.

    Args:
        ref_a, ref_b: the two clips (placed in one world).
        transition: the timing.
        frame_s: the clip's frame time (s).
        lead_s: pure A kept before the blend (s).
    """
    length = lead_s + transition.blend_s + transition.period_b_s + lead_s
    n = math.ceil(length / frame_s) + 1
    u = np.arange(n) * frame_s - lead_s
    weight = transition.weight(u)
    time_a, time_b = transition.clip_times_s(u)
    a, b = sample_reference(ref_a, time_a), sample_reference(ref_b, time_b)
    blended = blend_samples(a, b, weight)
    down_a, off_a = signed_contact_times_s(ref_a, time_a)
    down_b, off_b = signed_contact_times_s(ref_b, time_b)
    w = weight[:, None]
    contact = blended_contact(
        a.contact[0], (1 - w) * down_a + w * down_b, (1 - w) * off_a + w * off_b
    )
    inertia = (1 - weight)[:, None, None] * ref_a.mean_inertia_body_kgm2 + weight[
        :, None, None
    ] * ref_b.mean_inertia_body_kgm2
    offsets = ref_a.contact_offsets_m  # (F, K, 3) in each foot's heading frame
    heading = yaw_matrix(blended["foot_yaw_rad"])  # (N, F, 3, 3)
    points = blended["foot_pos_m"][:, :, None, :] + np.einsum("nfij,fkj->nfki", heading, offsets)
    return ReferenceSRB(
        name=f"{ref_a.name}->{ref_b.name}",
        key=_key("transition", ref_a.key, ref_b.key, transition, frame_s, lead_s),
        dt_s=float(frame_s),
        loop=False,
        mass_kg=ref_a.mass_kg,
        com_pos_m=blended["com_pos_m"],
        com_vel_mps=blended["com_vel_mps"],
        rot=blended["rot"],
        ang_vel_radps=blended["ang_vel_radps"],
        inertia_body_kgm2=inertia,
        contact=contact,
        foot_pos_m=blended["foot_pos_m"],
        foot_yaw_rad=blended["foot_yaw_rad"],
        contact_points_m=points,
        contact_offsets_m=offsets,
        cycle_offset_m=np.zeros(3),
        cycle_yaw_rad=0.0,  # an open clip: no cycle
        turn_deg=0.0,
        loop_drift_deg=0.0,
        ground_height_m=0.0,
        contact_params=ref_a.contact_params,
    )
