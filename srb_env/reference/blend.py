"""Blending two reference SRB motions aligned by phase: the transition between controllers.

A transition from controller A (clip A, period T_A) to controller B (clip B, period T_B)
starts at A's reference time tau_A0 and lasts ``blend_s`` seconds of reference time u
(wall time at phase rate 1). It starts at a matched gait event
(:func:`event_matched_start_s`: A's next touch-down, B where its next lift-off is as far
ahead). Both clips share one phase phi, in cycles, from there, and phi advances at the
blended rate ``dphi/du = (1 - w) / T_A + w / T_B``; each clip is read at its own time
tau_X = tau_X0 + (phi - phi_0) T_X. The weight w(u) rises from 0 to 1 over the blend as a
smoothstep (3 x^2 - 2 x^3, x = u / blend_s), so the blended reference has no kink at
either end.

* Positions, velocities and foot positions are interpolated linearly, orientations by
  slerp ``R_A exp(w log(R_A^T R_B))``, foot headings along the shorter arc. Clip B is
  first placed (:class:`Placement`: a turn about world z and a horizontal shift) so that
  its SRB at tau_B0 lies on A's at tau_A0.
* Contacts (supplement, "Foot touch down / off time in the blending experiments": the
  signed distances to each foot's touch-down and touch-off are interpolated, and the
  state changes where the interpolated distance becomes 0): per foot each clip's events
  are counted by a gait counter (:func:`gait_counter`: 2 k + s in the k-th stance, s
  its elapsed fraction, 2 k + 1 + s in the swing after), so ``n - counter`` is the
  signed distance to event n in units of the phase it ends. The two clips' counters
  are paired event by event (B's shifted by whole cycles to within 1 of A's at the
  start), interpolated with w (:func:`blended_counter`), and the blended foot changes
  state where the interpolated counter crosses an integer (:func:`counter_contact`).
  Pairing the *same* event in both clips keeps every blended stance and swing near the
  clips' own lengths; signed seconds to each clip's *nearest* event, which reset at the
  clip's own events, missed lift-offs (stances of 1.3 s and double stances of 0.7 s
  from the run into the walk, whose own are 0.8 and 0.17 s; docs/steering.md).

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


@dataclass(frozen=True)
class Transition:
    """The timing of one blend from clip A into clip B (module docstring).

    Attributes:
        period_a_s, period_b_s: T_A, T_B (s), > 0.
        start_a_s: tau_A0, clip A's time where the blend starts (s).
        start_b_s: tau_B0, clip B's time there (s), :func:`event_matched_start_s`.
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


def gait_counter(ref: ReferenceSRB, time_s: np.ndarray) -> np.ndarray:
    """Per foot, the clip's contact events counted with their fractions (cycles of
    stance and swing): 2 k + s in the k-th stance, s in [0, 1) its elapsed fraction,
    2 k + 1 + s in the swing after it. The counter rises monotonically, by 1 at each
    phase's end, so ``floor`` of it is even exactly in stance; ``n - counter`` is the
    signed distance to event n (touch-down for even n, touch-off for odd n) in units
    of the phase it ends. A loop's counter is absolute (k counts across cycles); an open
    clip's holds its state before its first event and after its last, and a foot without
    events holds one value (swing, or stance when it never lifts).

    Args:
        ref: the clip.
        time_s: (N,) reference times (s).

    Returns:
        (N, F) counters.
    """
    tau = np.atleast_1d(np.asarray(time_s, dtype=float))
    period = ref.duration_s
    out = np.empty((len(tau), ref.contact.shape[1]))
    for j, intervals in enumerate(ref.intervals()):
        if len(intervals) == 0:
            out[:, j] = -0.5  # always in swing
        elif ref.loop and np.isclose(intervals[:, 1] - intervals[:, 0], period).all():
            out[:, j] = 0.5  # always in stance
        elif ref.loop:
            first = math.floor(tau.min() / period) - 1
            cycles = np.arange(first, math.floor(tau.max() / period) + 2)
            events = (intervals[None] + cycles[:, None, None] * period).reshape(-1)
            counts = 2 * len(intervals) * first + np.arange(len(events), dtype=float)
            out[:, j] = np.interp(tau, events, counts)
        else:
            events = intervals.reshape(-1)
            counts = np.arange(len(events), dtype=float)
            out[:, j] = np.interp(tau, events, counts, left=-0.5, right=counts[-1] + 0.5)
    return out


def counter_contact(counter: np.ndarray) -> np.ndarray:
    """Stance flags of (N, F) gait counters (:func:`gait_counter`): ``floor`` even."""
    return np.floor(counter).astype(np.int64) % 2 == 0


def blended_counter(counter_a: np.ndarray, counter_b: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The blended motion's gait counters (supplement, "Foot touch down / off time in the
    blending experiments").

    The two clips' counters are paired event by event: B's is shifted by an even number
    (whole stance-swing cycles, so its flags do not change) to within 1 of A's at the
    first sample. Then the signed distance to each event, ``n - counter``, is
    interpolated with the weight, and the blended foot changes state where the
    interpolated distance crosses 0, i.e. where the interpolated counter crosses n. The
    counters interpolated are those of the *same* event in both clips, so every blended
    stance and swing lies between the clips' own; a running maximum keeps events from
    un-happening while the weight rises. At weight 0 the result is A's counter, at
    weight 1 B's (shifted): the flags are each clip's own there.

    Args:
        counter_a, counter_b: (N, F) counters of the two clips at their own times.
        weight: (N,) weights of B, 0 at the first sample.

    Returns:
        (N, F) blended counters.
    """
    shift = 2.0 * np.round((counter_a[0] - counter_b[0]) / 2.0)
    w = np.asarray(weight, dtype=float)[:, None]
    return np.maximum.accumulate((1 - w) * counter_a + w * (counter_b + shift), axis=0)


#: Touch-downs this close (s) count as one in :func:`event_matched_start_s`.
TOGETHER_S = 0.05
#: Step of the search over start times of :func:`event_matched_start_s` (s).
START_SEARCH_STEP_S = 1.0 / 240.0


def time_to_lift_off_s(ref: ReferenceSRB, time_s: np.ndarray) -> np.ndarray:
    """(N,) the time (s) from each of ``time_s`` until the clip's next lift-off of a foot
    in stance (inf in a flight, and where no stance foot lifts off again)."""
    period = ref.duration_s if ref.loop else 0.0
    tau = np.atleast_1d(np.asarray(time_s, dtype=float))
    tau = tau % period if period else tau
    out = np.full(len(tau), np.inf)
    for intervals in ref.intervals():
        for shift in (-period, 0.0, period) if period else (0.0,):
            start, stop = intervals[:, 0] + shift, intervals[:, 1] + shift
            inside = (start[None] <= tau[:, None]) & (tau[:, None] < stop[None])
            left = np.where(inside, stop[None] - tau[:, None], np.inf).min(axis=1)
            out = np.minimum(out, left)
    return out


def event_matched_start_s(
    ref_a: ReferenceSRB, ref_b: ReferenceSRB, time_a_s: float, step_s: float = START_SEARCH_STEP_S
) -> tuple[float, float]:
    """(tau_A0, tau_B0): where a transition asked for at A's time ``time_a_s`` starts.

    A starts it at its next touch-down (within its next cycle; now when none comes;
    feet landing within ``TOGETHER_S`` of each other land as one), when a new stance
    begins. B starts at the
    time of its cycle with the same feet in stance (else the fewest differing) whose next
    lift-off is as far ahead as A's there (the signed time to touch-off of the
    supplement's blending rule, matched at the start): a walk's touch-down (0.17 s of
    double stance ahead) meets a jump's crouch 0.16 s before its take-off, where the
    walking body's momentum goes into the jump rather than into the jump's standing
    stance, which cannot absorb it; a jump's landing meets a walk's touch-down; a walk's
    touch-down meets a run's on the same side. Ties go to the pairing of the feet's gait
    counters (:func:`gait_counter`, modulo a stance-swing cycle) that differs least.

    Args:
        ref_a, ref_b: the clips.
        time_a_s: A's reference time when the transition is asked for (s).
        step_s: the search's step (s), > 0.

    Returns:
        (tau_A0 >= ``time_a_s``, tau_B0 in [0, T_B)).
    """
    horizon = ref_a.duration_s if ref_a.loop else max(ref_a.duration_s - time_a_s, 0.0)
    tau = time_a_s + np.arange(0.0, horizon + step_s, step_s)
    stance = counter_contact(gait_counter(ref_a, tau))
    down = np.flatnonzero((stance[1:] & ~stance[:-1]).any(axis=1))
    if len(down):  # feet landing together (a jump's, 16 ms apart) land as one
        down = down[tau[down] <= tau[down[0]] + TOGETHER_S]
    start_a = float(tau[down[-1] + 1]) if len(down) else float(time_a_s)
    tau_b = np.arange(0.0, ref_b.duration_s, step_s)
    with np.errstate(invalid="ignore"):  # inf - inf: neither lifts a foot off
        gap = np.abs(time_to_lift_off_s(ref_b, tau_b) - time_to_lift_off_s(ref_a, start_a)[0])
    gap = np.where(np.isnan(gap), 0.0, gap)
    counter_a, counter_b = gait_counter(ref_a, start_a), gait_counter(ref_b, tau_b)
    unlike = (counter_contact(counter_b) != counter_contact(counter_a)).sum(axis=1)
    lead = counter_b - counter_a
    lead -= 2.0 * np.round(lead / 2.0)
    # the feet in stance first, the lift-off gap next (to the search's step), the
    # counters last
    cost = (
        unlike * 1e6
        + np.round(np.minimum(gap, 1e3) / step_s)
        + (lead**2).sum(axis=1) / (2.0 * ref_b.contact.shape[1])
    )
    return start_a, float(tau_b[int(np.argmin(cost))])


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
    counter = blended_counter(gait_counter(ref_a, time_a), gait_counter(ref_b, time_b), weight)
    contact = counter_contact(counter)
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
