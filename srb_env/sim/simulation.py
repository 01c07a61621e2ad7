"""``Simulation``: the SRB character in its world, one policy step at a time.

It owns everything that moves: the body and its contact QP
(:class:`srb_env.sim.srb_sim.SrbSimulator`), the feet (eq. 2-3), the reference clock tau
and the push in progress. It is built from a frozen :class:`SimConfig` and knows nothing
of observations, rewards or episodes (those are the task's, :mod:`srb_env.task`).

One :meth:`Simulation.step` takes a :class:`Control` (landing offsets, velocity offsets,
phase rate) and runs ``sim_hz / policy_hz`` QP steps; each QP step

1. samples the reference at tau; its contact schedule sets each foot's stance; swing feet
   filter towards their landing targets (eq. 1-4);
2. sends the stance feet's toe/heel points on the terrain to the contact QP with the PD
   acceleration towards the tracking target (target velocity = reference velocity plus
   the control's offsets);
3. integrates the body under the contact forces, gravity, any push and the reaction of
   any box the hands push (:mod:`srb_env.objects`), moves the boxes, and advances tau by
   ``phase_rate * dt``.

:meth:`Simulation.snapshot` is the one public view of the state, read by the task's
callers, the rollout recorder, the evaluation loop and the renderer.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Any, NamedTuple

import numpy as np

from srb_env.compiled import specialise
from srb_env.objects import (
    BoxState,
    HandContact,
    advance_box,
    box_corners_m,
    hand_contact,
    over_footprint,
    placed_box,
)
from srb_env.reference import ReferenceSRB
from srb_env.reference.clip import announce, load_clip
from srb_env.sim.config import (
    SimConfig,
    Steering,
    capture_s_per_sqrt_m,
    checked_setting,
    pull_radius_m,
    steering,
)
from srb_env.sim.contact_qp import ContactQpSettings, ContactSolution
from srb_env.sim.feet import ContactGeometry, FootState, place_contact_points
from srb_env.sim.policy_step import PolicyStep, PushInput
from srb_env.sim.reference_clock import (
    NO_ANCHOR,
    Anchor,
    ReferenceClock,
    ReferenceState,
    anchored_reference,
    reference_at,
)
from srb_env.sim.rigid_body import (
    RigidBodyParams,
    RigidBodyState,
    StateRecord,
    wrench_of_point_force,
)
from srb_env.sim.srb_sim import SrbSimulator, pd_gains
from srb_env.sim.substep import Control, SubstepConstants, substep_inputs, tracking_target
from srb_env.spatial import heading_rad, so3_exp
from srb_env.terrain import Terrain, make_terrain, surface_point

#: Time constant (s) of the low-pass of the boxes' reaction that the landings lean into.
_LEAN_TIME_S = 0.3
#: Gain on the static lean h F / (m g): the landing targets are reached only at the
#: touch-down, and the COM travels on over the stance. Chosen by a sweep of the walk
#: pushing 20 kg on friction 0.5 (benchmarks/box_push.py; docs/objects.md, "The lean").
_LEAN_GAIN = 1.9
#: The largest lean (m): about a foot's length.
_LEAN_MAX_M = 0.25


class StepResult(NamedTuple):
    """What one policy step of the simulation did (its last QP step's solution).

    Attributes:
        contact: the last QP step's solution (forces, acceleration, report).
        fallback: any QP step of the policy step fell back (projected or ballistic).
        qp_iterations: the QP solver's iterations over the policy step's QP steps (OSQP's ADMM
            iterations, or the box solver's factorisations).
    """

    contact: ContactSolution
    fallback: bool
    qp_iterations: int


class StatePerturbation(NamedTuple):
    """A change of the SRB's state at a reset (reset noise), world frame.

    Attributes:
        rotation_rad: (3,) rotation vector turning the reference orientation (rad).
        linear_velocity_mps: (3,) added to the COM velocity (m/s).
        angular_velocity_radps: (3,) added to the angular velocity (rad/s).
        position_m: (3,) added to the COM position (m); the feet stay where the
            reference has them, so a horizontal one starts the body off its support.
    """

    rotation_rad: np.ndarray
    linear_velocity_mps: np.ndarray
    angular_velocity_radps: np.ndarray
    position_m: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)


class CompiledAdvance(NamedTuple):
    """What compiled env steps changed besides the arrays they advanced in place
    (:meth:`Simulation.commit_compiled_step`), after the last of them.

    Attributes:
        steps: policy steps since the reset.
        tau_s: the reference time (s).
        push_steps_left: QP steps the push still acts.
        pushed: the last QP step was pushed.
        phase_rate: the last step's phase rate.
        tracking_com_pos_m: (3,) the tracking target (a new array).
    """

    steps: int
    tau_s: float
    push_steps_left: int
    pushed: bool
    phase_rate: float
    tracking_com_pos_m: np.ndarray


class Snapshot(NamedTuple):
    """The simulation's state after the last step (or the reset), as copies; world frame,
    z up, SI units, F = 2 feet [left, right], K contact points per foot.

    Attributes:
        time_s: simulated time since the reset.
        steps: policy steps since the reset.
        reference_time_s: tau, the reference time (phase-adjusted, grows across cycles).
        phase_rad: psi in [0, 2 pi).
        phase_rate: dpsi/dt over the reference's in the last step (1 after a reset).
        com_pos_m, rot, lin_vel_mps, ang_vel_radps: the SRB: COM (3,), orientation
            (3, 3), velocities (3,), (3,).
        foot_pos_m: (F, 3) feet on the terrain; foot_vel_mps: (F, 2) their horizontal
            velocities; foot_yaw_rad: (F,) headings; contact: (F,) stance flags.
        contact_points_m, contact_force_n: (F, K, 3) the contact points and the forces
            there in the last QP step (zero for swing feet; zero after a reset).
        push_force_n, push_point_m: (3,) the push acting in the last QP step and its
            point (zero and the COM when none).
        reference: the reference at tau as tracked: the clip's (on z = 0 ground), moved by
            the anchor with ``reference_anchor="root"``.
        reference_com_pos_m: (3,) that reference COM lifted by the terrain under it.
        tracking_com_pos_m: (3,) the COM the PD law and the reward track (with
            ``reference_anchor="body"``, at the SRB's own horizontal position).
        tracking_rot: (3, 3) the orientation they track (the reference's, anchored).
        box_center_m: (B, 3) the centres of the boxes (``obstacles``; B = 0 without).
        box_vel_mps: (B, 3) their velocities.
        box_force_n: (B, 3) the character's force on each in the last QP step.
        hand_point_m: (B, 3) the hands on each box's face (their rest reach when off it).
        hands_on_box: (B,) the arms push each box.
        box_penetration_m: (B,) how far the chest is inside each box (m).
    """

    time_s: float
    steps: int
    reference_time_s: float
    phase_rad: float
    phase_rate: float
    com_pos_m: np.ndarray
    rot: np.ndarray
    lin_vel_mps: np.ndarray
    ang_vel_radps: np.ndarray
    foot_pos_m: np.ndarray
    foot_vel_mps: np.ndarray
    foot_yaw_rad: np.ndarray
    contact: np.ndarray
    contact_points_m: np.ndarray
    contact_force_n: np.ndarray
    push_force_n: np.ndarray
    push_point_m: np.ndarray
    reference: ReferenceState
    reference_com_pos_m: np.ndarray
    tracking_com_pos_m: np.ndarray
    tracking_rot: np.ndarray
    box_center_m: np.ndarray
    box_vel_mps: np.ndarray
    box_force_n: np.ndarray
    hand_point_m: np.ndarray
    hands_on_box: np.ndarray
    box_penetration_m: np.ndarray


class Simulation:
    """The SRB, its feet, the reference clock and pushes (see the module docstring).

    Args:
        config: what to simulate; :meth:`configure` changes it between episodes.

    Raises:
        ValueError: a clip or terrain that cannot be loaded (named).
    """

    def __init__(self, config: SimConfig):
        self.clip = load_clip(config.motion, config.clip)
        announce(self.clip)
        self.motion, self.ref = self.clip.motion, self.clip.ref
        # the configured clip's clock; ``play`` swaps in another until the next reset
        self.clock = self._own_clock = ReferenceClock(self.ref)
        offsets = self.ref.contact_offsets_m
        self.contacts = ContactGeometry.empty(offsets.shape[0] * offsets.shape[1])
        self._forces_n = np.zeros_like(self.contacts.points_m)
        self._config: SimConfig | None = None
        self._now: ReferenceState | None = None
        self._now_stale = False
        self.configure(config)

    # ------------------------------------------------------------ configuration

    @property
    def config(self) -> SimConfig:
        """The configuration in force (frozen; change it with :meth:`configure`)."""
        return self._config

    def configure(self, config: SimConfig) -> None:
        """Rebuild everything derived from the configuration (terrain, body, QP, feet,
        gains); the next :meth:`step` needs a :meth:`reset` first. A configuration that
        differs only in its terrain swaps the terrain alone (a new terrain each episode:
        episode randomisation), with the same trajectories after the reset.

        Raises:
            ValueError: ``config.motion`` differs from the clip this simulation plays
                (a simulation's reference is fixed; build another for another clip).
        """
        if self._config is not None and (
            config.motion != self._config.motion or config.clip != self._config.clip
        ):
            raise ValueError(
                f"motion {config.motion!r}: this simulation plays {self._config.motion!r}; "
                "build a new env for another clip"
            )
        if self._config is not None and _same_but_terrain(config, self._config):
            self._config = config
            self._set_terrain(make_terrain(**config.terrain))
            return
        self._config = config
        self.clock = self._own_clock
        self.terrain: Terrain = make_terrain(**config.terrain)
        inertia = self.ref.mean_inertia_body_kgm2
        self.body_params = RigidBodyParams(
            self.ref.mass_kg, 0.5 * (inertia + inertia.T), config.gravity_mps2
        )
        self.srb = SrbSimulator(
            self.body_params,
            RigidBodyState(),
            ContactQpSettings(
                friction_mu=config.friction_mu,
                max_contacts=len(self._forces_n),
                solver=config.qp_solver,
                max_normal_force_n=config.max_normal_force_n,
                yaw_weight=config.qp_yaw_weight,
            ),
        )
        self.feet = FootState(config.alpha)
        self._constants = SubstepConstants(
            reference=self.clock.table,
            surface=self.terrain.surface,
            contact_offsets_m=np.ascontiguousarray(self.ref.contact_offsets_m, dtype=float),
            gains=config.pd_gains,
            feet_filter=self.feet.filter_record(config.dt_s),
            pull_radius_m=config.pull_radius_m,
            capture_s_per_sqrt_m=config.capture_s_per_sqrt_m,
            takeoff_yaw_gain=config.takeoff_yaw_gain,
        )
        self._steering = config.steering
        self._body = self.srb.state.record
        self._now = None
        self._anchor = NO_ANCHOR
        self._boxes: list[BoxState] = []  # placed at each reset
        self._box_touch: list[HandContact] = []
        # "root" anchor: the SRB's (x, y, yaw) after each of the last policy steps, as far
        # back as two clip frames (the authors' re-anchoring delay).
        self._anchor_delay_s = 2 * self.ref.dt_s
        self._root_steps_back = max(1, round(self._anchor_delay_s * config.policy_hz))
        self._root_history: deque[tuple[float, float, float]] = deque(
            maxlen=self._root_steps_back + 1
        )
        self._bind_kernels()

    def _set_terrain(self, terrain: Terrain) -> None:
        """Another ground under the same simulation: its compiled surface has the record
        type the kernels were bound to, so nothing is rebuilt but the box solver's
        binding (a new terrain each episode costs no QP or kernel set-up)."""
        self.terrain = terrain
        self._constants = self._constants._replace(surface=terrain.surface)
        self._now = None
        self._bind_policy_step()

    def _bind_kernels(self) -> None:
        """Bind the per-step kernels to this configuration's record types."""
        body = self._body
        control = Control(np.zeros((2, 2)), np.zeros(6), 1.0)
        # First: at a cold start the compile's helper process needs it soon after
        # (kernel_warmup), and then loads it from numba's cache instead of compiling it too.
        self._reference_at = specialise(reference_at, 0.0, self.clock.table)
        self._substep = specialise(
            substep_inputs,
            0.0,
            np.zeros(2),
            self._constants,
            NO_ANCHOR,
            body,
            control,
            self.feet.record,
            self.contacts,
        )
        self._anchored_reference = specialise(anchored_reference, 0.0, self.clock.table, NO_ANCHOR)
        self._tracking_target = specialise(
            tracking_target, np.zeros(3), np.zeros(3), math.inf, self.terrain.surface
        )
        self._bind_policy_step()

    def _bind_policy_step(self, same_clip: bool = False) -> None:
        """qp_solver "box": a policy step's QP steps in one compiled call (policy_step.py),
        bound to the clip being played and the gains and capture term in force. It is
        bound where it is next used (:attr:`policy_step`): binding costs several steps,
        and a blend changes the gains and the capture gain between two steps. With
        ``same_clip`` only values changed (gains, capture term, path pull, contact
        limits), and the step in force is rebound to them (``PolicyStep.rebound``)."""
        if not same_clip:
            self._policy_step = None
        self._policy_step_unbound = self._config.qp_solver == "box"

    # ------------------------------------------------------------ what is played

    def play(self, ref: ReferenceSRB, reference_time_s: float) -> None:
        """Track ``ref`` from now on, from its time ``reference_time_s``: a transition
        between controllers (docs/steering.md). The body, the feet, the push, the anchor's
        history and the body's inertia stay; the next :meth:`reset` plays the configured
        clip again.

        Raises:
            RuntimeError: no reset yet.
            ValueError: a clip with another number of feet or contact points, or a
                non-finite time.
        """
        if self._now is None:
            raise RuntimeError("call reset() before play()")
        if ref.contact_offsets_m.shape != self.ref.contact_offsets_m.shape:
            raise ValueError(
                f"play: clip {ref.name!r} has feet x points {ref.contact_offsets_m.shape[:2]}, "
                f"the simulation's {self.ref.contact_offsets_m.shape[:2]}"
            )
        tau = float(reference_time_s)
        if not math.isfinite(tau):
            raise ValueError(f"play: reference_time_s must be finite, got {tau}")
        self._swap(ReferenceClock(ref))
        self._tau_s = tau
        self._set_reference()

    def set_gains(
        self, kp: float, kd: float, kp_yaw: float | None = None, kd_yaw: float | None = None
    ) -> None:
        """The PD law's stiffness kp (1/s^2) and damping kd (1/s), and its yaw row's
        (None: kp, kd), from the next step on (a controller's own gains during a
        transition); the next :meth:`reset` restores the configured ones.

        Raises:
            ValueError: a negative or non-finite gain.
        """
        gains = pd_gains(kp, kd, kp_yaw, kd_yaw)
        for name in ("kp", "kd", "kp_yaw", "kd_yaw"):
            value = getattr(gains, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"set_gains: {name} must be finite and >= 0, got {value}")
        if gains != self._constants.gains:
            self._swap(self.clock, gains=gains)

    def set_capture_gain(self, capture_gain: float) -> None:
        """The capture-point landing term's k (``SimConfig.capture_gain``) from the next
        step on (a controller's own during a transition); the next :meth:`reset`
        restores the configured one.

        Raises:
            TypeError, ValueError: k not a finite number >= 0, or k > 0 without gravity.
        """
        time = capture_s_per_sqrt_m(capture_gain, self._config.gravity_mps2)
        if time != self._constants.capture_s_per_sqrt_m:
            self._swap(self.clock, capture_s_per_sqrt_m=time)

    def set_takeoff_yaw_gain(self, takeoff_yaw_gain: float) -> None:
        """The take-off yaw rule's c (``SimConfig.takeoff_yaw_gain``) from the next step
        on (a controller's own during a transition); the next :meth:`reset` restores the
        configured one.

        Raises:
            TypeError, ValueError: c not a finite number >= 0.
        """
        gain = checked_setting("takeoff_yaw_gain", takeoff_yaw_gain)
        if gain != self._constants.takeoff_yaw_gain:
            self._swap(self.clock, takeoff_yaw_gain=gain)

    def set_path_pull(self, path_pull_m: float) -> None:
        """With the "body" anchor, how far the tracked COM may lie from the SRB's
        (``SimConfig.path_pull_m``) from the next step on (a controller's own during a
        transition); the next :meth:`reset` restores the configured one.

        Raises:
            ValueError: a negative or non-finite length, or one > 0 without the "body"
                anchor.
        """
        radius_m = pull_radius_m(self._config.reference_anchor, path_pull_m)
        if radius_m != self._constants.pull_radius_m:
            self._swap(self.clock, pull_radius_m=radius_m)

    def set_contact_limits(self, max_normal_force_n: float | None, qp_yaw_weight: float) -> None:
        """The contact QP's normal-force cap per point (N; None: none) and yaw weight
        (``SimConfig.max_normal_force_n``, ``qp_yaw_weight``) from the next step on (a
        controller's own during a transition); the next :meth:`reset` restores the
        configured ones.

        Raises:
            TypeError, ValueError: a bad cap or weight (named).
        """
        qp = self.srb.qp
        before = qp.settings
        qp.set_limits(max_normal_force_n, qp_yaw_weight)
        if qp.settings != before:
            self._bind_policy_step(same_clip=True)

    def set_steering(self, lead_deg: float, inside_stance: bool = False) -> None:
        """With the "root" anchor, the steer lead (deg) and its gate on the inside foot
        (:class:`srb_env.sim.config.Steering`) from the next step on (a controller's own
        during a transition); the next :meth:`reset` restores the configured ones.

        Raises:
            TypeError, ValueError: a lead that is not a finite number >= 0, or a gate that
                is not a bool (named).
        """
        self._steering = steering(lead_deg, inside_stance)

    @property
    def steering(self) -> Steering:
        """The steer lead and its gate in force."""
        return self._steering

    def _swap(self, clock: ReferenceClock, **constants: Any) -> None:
        """Play ``clock``'s clip with the :class:`SubstepConstants` fields ``constants``
        (``gains``, ``capture_s_per_sqrt_m``, ``takeoff_yaw_gain``, ``pull_radius_m``) in
        place of those in force (same record types: no new compilation)."""
        same_clip = clock is self.clock
        self.clock = clock
        self._constants = self._constants._replace(reference=clock.table, **constants)
        self._bind_policy_step(same_clip)

    # ------------------------------------------------------------ state

    @property
    def body(self) -> StateRecord:
        """The SRB state's arrays (live; read-only by convention)."""
        return self._body

    @property
    def reference(self) -> ReferenceState:
        """The reference at the current reference time as the simulation tracks it (the
        clip's, z = 0; with ``reference_anchor="root"`` moved by :attr:`anchor`)."""
        if self._now is None:
            raise RuntimeError("call reset() first")
        if self._now_stale:  # after a compiled env step: read where it left tau
            self._set_reference()
        return self._now

    @property
    def tracking_com_pos_m(self) -> np.ndarray:
        """(3,) the COM the PD law and the reward track now (see ``reference_anchor``)."""
        return self._tracking_com_m

    @property
    def reference_time_s(self) -> float:
        """tau (s)."""
        return self._tau_s

    @property
    def anchor(self) -> Anchor:
        """Where the reference is moved for the next step (``NO_ANCHOR`` but for "root")."""
        return self._anchor

    @property
    def phase_rate(self) -> float:
        """dpsi/dt over the reference's in the last step (1 after a reset)."""
        return self._rate

    def reference_com_pos_m(self) -> np.ndarray:
        """(3,) the reference COM now, lifted by the terrain under it (a new array)."""
        now = self.reference
        return self._tracking_target(now.com_pos_m, now.com_pos_m, math.inf, self.terrain.surface)

    def push_in_last_step(self) -> tuple[np.ndarray, np.ndarray]:
        """The push force (3,) acting in the last QP step and its point (3,), world frame
        (zero and the COM when none); new arrays."""
        if self._push_now is None:
            return np.zeros(3), self._body.position_m.copy()
        force, point = self._push_now
        return force.copy(), point.copy()

    @property
    def steps(self) -> int:
        """Policy steps since the reset."""
        return self._steps

    @property
    def policy_dt_s(self) -> float:
        """One policy step (s)."""
        return 1.0 / self._config.policy_hz

    def ground_height_m(self, x_m: float, y_m: float) -> float:
        """Terrain height (m) at world (x, y)."""
        return surface_point(self.terrain.surface, float(x_m), float(y_m))[0]

    def com_height_m(self) -> float:
        """y: the SRB's COM height above the terrain under it (m)."""
        position = self._body.position_m
        return float(position[2]) - self.ground_height_m(position[0], position[1])

    def next_touchdowns_s(self) -> np.ndarray:
        """(F,) each foot's next touch-down in reference time (inf: none ahead)."""
        return self.clock.next_touchdowns_s(self._tau_s)

    # ------------------------------------------------------------ dynamics

    def start_position_m(self, reference_time_s: float) -> np.ndarray:
        """(3,) where :meth:`reset` at ``reference_time_s`` puts the COM before the terrain
        lifts it: the configured clip's reference COM there (a new array)."""
        return np.array(self._own_clock.at(float(reference_time_s)).com_pos_m)

    def reset(self, reference_time_s: float, perturbation: StatePerturbation | None = None) -> None:
        """Put the SRB on the reference state at tau = ``reference_time_s``, its feet where
        the reference has them, at rest (no push, zero contact forces); a
        ``perturbation`` (reset noise) turns the body and changes its velocities.

        Raises:
            ValueError: a non-finite time or perturbation.
        """
        tau = float(reference_time_s)
        if not math.isfinite(tau):
            raise ValueError(f"reference_time_s must be finite, got {tau}")
        if not self.plays_configured_controller:
            config = self._config
            self.srb.qp.set_limits(config.max_normal_force_n, config.qp_yaw_weight)
            self._swap(
                self._own_clock,
                gains=config.pd_gains,
                capture_s_per_sqrt_m=config.capture_s_per_sqrt_m,
                takeoff_yaw_gain=config.takeoff_yaw_gain,
                pull_radius_m=config.pull_radius_m,
            )
        self._steering = self._config.steering
        now = self._reference_at(tau, self.clock.table)
        com = self._tracking_target(now.com_pos_m, now.com_pos_m, math.inf, self.terrain.surface)
        self._anchor = NO_ANCHOR
        # The QP's solvers restart cold (zero warm start), so a seeded reset does not
        # depend on history (tested).
        state = RigidBodyState(com, now.rot, now.com_vel_mps, now.ang_vel_radps)
        self.srb.reset(state if perturbation is None else _perturbed(state, perturbation))
        self._body = self.srb.state.record
        self.feet.reset(now.foot_pos_m[:, :2], now.foot_yaw_rad, now.contact)
        offsets = self._constants.contact_offsets_m
        per_foot = offsets.shape[1]
        points, normals = self.contacts.points_m, self.contacts.normals
        particles = self.feet.record.particles  # the types substep_inputs passes: one compile
        place_contact_points(
            particles[:, :2, 0], particles[:, 2, 0], offsets, self.terrain.surface, points, normals
        )
        self.contacts.active[:] = np.repeat(self.feet.stance, per_foot)
        self._forces_n[:] = 0.0
        self._tau_s, self._steps, self._rate = tau, 0, 1.0
        self._push_force_n = np.zeros(3)
        self._push_point_body_m = np.zeros(3)
        self._push_steps_left = 0
        self._push_now: tuple[np.ndarray, np.ndarray] | None = None
        if self._config.reference_anchor == "root":
            # As if the SRB had followed the clip so far: the first anchor is the identity.
            self._root_history.clear()
            for back in range(self._root_steps_back, 0, -1):
                past = self._reference_at(tau - back * self.policy_dt_s, self.clock.table)
                self._root_history.append(_root_of(past.com_pos_m, past.rot))
        self._record_root()
        self._set_reference()
        self._place_boxes()

    def _place_boxes(self) -> None:
        """Put each box ahead of the SRB on the reference's path (its spec's distance along
        the direction the clip travels in a cycle; the SRB's heading for a clip that
        stays in place), at rest.

        Raises:
            ValueError: a box over the SRB's chest or one of its feet at the reset.
        """
        body = self._body
        travel = self.ref.cycle_offset_m[:2]
        if np.hypot(*travel) > 0.1:
            heading = math.atan2(travel[1], travel[0])
        else:
            heading = heading_rad(body.rotation)
        self._boxes = [
            placed_box(spec, body.position_m, heading) for spec in self._config.obstacles
        ]
        self._box_touch = []
        self._reaction_n = np.zeros(2)
        for k, (spec, box) in enumerate(zip(self._config.obstacles, self._boxes, strict=True)):
            touch = self._box_contact(k)
            inside = [i for i, xy in enumerate(self.feet.xy_m) if over_footprint(spec, box, xy)]
            if touch.penetration_m > 0 or inside:
                raise ValueError(
                    f"obstacles[{k}]: the box is inside the character at the reset "
                    f"(chest {touch.penetration_m:.3f} m into it, feet over it: {inside}); "
                    f"place it farther than distance_m={spec.distance_m}"
                )
            self._box_touch.append(touch)

    def _box_contact(self, k: int) -> HandContact:
        """The hands' and chest's contact with box ``k`` now."""
        box, body = self._boxes[k], self._body
        base_z = self.ground_height_m(*box.center_xy_m)
        return hand_contact(
            self._config.obstacles[k],
            box,
            body.position_m,
            body.rotation,
            (body.linear_velocity_mps, body.angular_velocity_radps),
            base_z,
        )

    def _external_wrench(self) -> np.ndarray | None:
        """The wrench of this QP step's push and box reactions on the SRB (None: none);
        advances the push's countdown and notes the box contacts."""
        body, wrench = self._body, None
        self._push_now = None
        if self._push_steps_left > 0:
            self._push_steps_left -= 1
            point = body.position_m + body.rotation @ self._push_point_body_m
            self._push_now = (self._push_force_n, point)
            wrench = wrench_of_point_force(body.position_m, self._push_force_n, point)
        if not self._boxes:
            return wrench
        for k in range(len(self._boxes)):
            touch = self._box_contact(k)
            self._box_touch[k] = touch
            if touch.force_on_box_n.any() or touch.penetration_m > 0:
                wrench = touch.wrench_on_body if wrench is None else wrench + touch.wrench_on_body
        return wrench

    def _advance_boxes(self, dt_s: float) -> None:
        gravity = self._config.gravity_mps2
        for k, (spec, touch) in enumerate(
            zip(self._config.obstacles, self._box_touch, strict=True)
        ):
            self._boxes[k] = advance_box(spec, self._boxes[k], touch.force_on_box_n, gravity, dt_s)

    def _lean_into_boxes(self, control: Control) -> Control:
        """The control with its landings moved against the boxes' sustained reaction.

        A steady horizontal force F on the body is carried without tipping when the
        ground's reaction points through the COM: the feet then land ``h F / (m g)``
        along F from under the COM (h: the COM's height), scaled by ``_LEAN_GAIN``. The
        reaction is low-passed over ``_LEAN_TIME_S`` so that an impact does not move the
        feet.
        """
        reaction = np.zeros(2)
        for touch in self._box_touch:
            reaction -= touch.force_on_box_n[:2]
        blend = min(1.0, self.policy_dt_s / _LEAN_TIME_S)
        self._reaction_n += blend * (reaction - self._reaction_n)
        body = self.body_params
        lean = (
            _LEAN_GAIN * self.com_height_m() * self._reaction_n / (body.mass_kg * body.gravity_mps2)
        )
        size = math.hypot(lean[0], lean[1])
        if size > _LEAN_MAX_M:
            lean *= _LEAN_MAX_M / size
        yaw = heading_rad(self._body.rotation)
        c, s = math.cos(yaw), math.sin(yaw)
        local = np.array([c * lean[0] + s * lean[1], -s * lean[0] + c * lean[1]])
        return control._replace(landing_xy_m=control.landing_xy_m + local)

    def push(
        self, force_n: np.ndarray, duration_s: float, point_body_m: np.ndarray = (0.0, 0.0, 0.0)
    ) -> None:
        """Push the body from the next QP step on (replaces a running push).

        Args:
            force_n: (3,) force, world frame (N), held constant.
            duration_s: duration (s), > 0; rounded to whole QP steps (at least 1), so the
                impulse is exactly ``force * steps * dt``.
            point_body_m: (3,) point of application in the body frame, relative to the
                COM (m); the origin applies no torque.

        Raises:
            ValueError: non-finite or mis-shaped inputs (named).
        """
        force = np.array(force_n, dtype=float)
        point = np.array(point_body_m, dtype=float)
        if force.shape != (3,) or not np.all(np.isfinite(force)):
            raise ValueError(f"push force_n must be a finite 3-vector, got {force_n!r}")
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"push point_body_m must be a finite 3-vector, got {point_body_m!r}")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"push duration_s must be finite and > 0, got {duration_s}")
        self._push_force_n = force
        self._push_point_body_m = point
        self._push_steps_left = max(1, round(duration_s * self._config.sim_hz))

    def step(self, control: Control) -> StepResult:
        """Advance one policy step under ``control`` (see the module docstring).

        Raises:
            RuntimeError: no reset since the last configuration.
            ValueError: a phase rate that is not finite and > 0.
        """
        if self._now is None:
            raise RuntimeError("call reset() before step()")
        rate = control.phase_rate
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"phase_rate must be finite and > 0, got {rate}")
        config, contacts, body = self._config, self.contacts, self._body
        dt_s = config.dt_s
        if self._boxes:
            control = self._lean_into_boxes(control)
        fallback, iterations = False, 0
        substeps = config.substeps
        policy_step = self.policy_step
        if policy_step is not None and not self._boxes:  # one compiled call
            done = policy_step(body, control, self._anchor, self._tau_s, self.push_input())
            solution, fallback, iterations = done.contact, done.fallback, done.qp_iterations
            self._tau_s, self._push_steps_left = done.tau_s, done.push_steps_left
            self._push_now = done.push_now
            substeps = 0
        for _ in range(substeps):
            qdd_des = self._substep(
                self._tau_s,
                self.clock.next_touchdowns_s(self._tau_s),
                self._constants,
                self._anchor,
                body,
                control,
                self.feet.record,
                contacts,
            )
            solution = self.srb.step(
                qdd_des,
                contacts.points_m,
                contacts.active,
                contacts.normals,
                dt_s,
                self._external_wrench(),
            )
            if self._boxes:
                self._advance_boxes(dt_s)
            fallback |= solution.fallback
            iterations += solution.iterations
            self._tau_s += rate * dt_s
        self._forces_n[:] = solution.forces_n
        self._steps += 1
        self._rate = rate
        self._record_root(control.heading_rad)
        self._set_reference()
        return StepResult(solution, fallback, iterations)

    @property
    def plays_configured_controller(self) -> bool:
        """Whether the configured clip is played with the configured gains, capture term,
        take-off yaw rule, path pull and contact limits (none set otherwise since the
        reset)."""
        config, constants, qp = self._config, self._constants, self.srb.qp.settings
        return (
            self.clock is self._own_clock
            and constants.gains == config.pd_gains
            and constants.capture_s_per_sqrt_m == config.capture_s_per_sqrt_m
            and constants.takeoff_yaw_gain == config.takeoff_yaw_gain
            and constants.pull_radius_m == config.pull_radius_m
            and qp.max_normal_force_n == config.max_normal_force_n
            and qp.yaw_weight == config.qp_yaw_weight
        )

    @property
    def policy_step(self) -> PolicyStep | None:
        """The compiled policy step bound to the clip played and the gains in force
        (``qp_solver="box"``; None for OSQP); a new object after every rebinding."""
        if self._policy_step_unbound:
            if self._policy_step is not None:  # the same clip, other values
                self._policy_step = self._policy_step.rebound(self._constants, self.srb.qp)
            else:
                self._policy_step = PolicyStep(
                    self._constants,
                    self.clock.ref,
                    self.srb.qp,
                    self.feet.record,
                    self.contacts,
                    (self._config.substeps, self._config.dt_s),
                    self._body,
                )
            self._policy_step_unbound = False
        return self._policy_step

    def push_input(self) -> PushInput:
        """The push in progress, as the compiled policy step takes it."""
        return PushInput(self._push_force_n, self._push_point_body_m, self._push_steps_left)

    def commit_compiled_step(self, advanced: CompiledAdvance) -> None:
        """Take over the state compiled env steps (:mod:`srb_env.envs.compiled_step`, one
        or a block's run of them) left after running :attr:`policy_step`'s kernel
        themselves: what :meth:`step` does after its compiled call, for the "world" and
        "body" anchors without boxes (the anchor stays :data:`NO_ANCHOR`). The reference
        at the new tau is read when asked for.

        Raises:
            ValueError: the "root" anchor or boxes (their steps run in Python).
        """
        if self._config.reference_anchor == "root" or self._boxes:
            raise ValueError("a compiled env step supports neither the root anchor nor boxes")
        self._tau_s, self._push_steps_left = advanced.tau_s, advanced.push_steps_left
        self._push_now = None
        if advanced.pushed:
            self._push_now = (self._push_force_n, self.policy_step.last_push_point_m())
        self._forces_n[:] = self.policy_step.last_forces_n()
        self._steps = advanced.steps
        self._rate = advanced.phase_rate
        self._tracking_com_m = advanced.tracking_com_pos_m
        self._now_stale = True

    def _record_root(self, command_rad: float = math.nan) -> None:
        """With the "root" anchor: note the SRB's root and re-anchor the reference so that
        its SRB two clip frames back lies (yaw, x, y) on the SRB then; with a heading
        command and a steer lead (:attr:`steering`), turned further towards the command by
        up to that lead over the SRB's heading now (with its gate, only while the foot on
        the inside of the turn is planted)."""
        if self._config.reference_anchor != "root":
            return
        self._root_history.append(_root_of(self._body.position_m, self._body.rotation))
        x, y, yaw = self._root_history[0]
        back = self._reference_at(self._tau_s - self._anchor_delay_s, self.clock.table)
        _, _, ref_yaw = _root_of(back.com_pos_m, back.rot)
        turn = yaw - ref_yaw
        lead = math.radians(self._steering.lead_deg)
        if lead > 0 and math.isfinite(command_rad):
            now_yaw = heading_rad(self._body.rotation)
            ahead = math.remainder(command_rad - now_yaw, 2 * math.pi)
            # The reference turns so that it faces up to ``lead`` beyond the body now.
            behind = math.remainder(now_yaw - yaw, 2 * math.pi)
            if self._steering.inside_stance and not self.feet.stance[inside_foot(ahead)]:
                lead = 0.0
            turn += behind + min(max(ahead, -lead), lead)
        c, s = math.cos(turn), math.sin(turn)
        ref_x, ref_y = back.com_pos_m[0], back.com_pos_m[1]
        shift = np.array([x - (c * ref_x - s * ref_y), y - (s * ref_x + c * ref_y)])
        self._anchor = Anchor(c, s, shift)

    def _set_reference(self) -> None:
        now = self._anchored_reference(self._tau_s, self.clock.table, self._anchor)
        self._now, self._now_stale = now, False
        self._tracking_com_m = self._tracking_target(
            now.com_pos_m,
            self._body.position_m,
            self._constants.pull_radius_m,
            self.terrain.surface,
        )

    # ------------------------------------------------------------ views

    def snapshot(self) -> Snapshot:
        """The state after the last step or reset, as copies (see :class:`Snapshot`)."""
        now = self.reference
        body, feet = self._body, self.feet
        n_feet = len(feet.stance)
        foot_z = self.terrain.height_m(feet.xy_m)
        push_force, push_point = self.push_in_last_step()
        return Snapshot(
            time_s=self._steps * self.policy_dt_s,
            steps=self._steps,
            reference_time_s=self._tau_s,
            phase_rad=now.phase_rad,
            phase_rate=self._rate,
            com_pos_m=body.position_m.copy(),
            rot=body.rotation.copy(),
            lin_vel_mps=body.linear_velocity_mps.copy(),
            ang_vel_radps=body.angular_velocity_radps.copy(),
            foot_pos_m=np.column_stack([feet.xy_m, foot_z]),
            foot_vel_mps=feet.vel_mps.copy(),
            foot_yaw_rad=feet.yaw_rad.copy(),
            contact=feet.stance.copy(),
            contact_points_m=self.contacts.points_m.reshape(n_feet, -1, 3).copy(),
            contact_force_n=self._forces_n.reshape(n_feet, -1, 3).copy(),
            push_force_n=push_force,
            push_point_m=push_point,
            reference=now,
            reference_com_pos_m=self.reference_com_pos_m(),
            tracking_com_pos_m=self._tracking_com_m.copy(),
            tracking_rot=now.rot.copy(),
            **self._box_views(),
        )

    def _box_views(self) -> dict[str, np.ndarray]:
        """The boxes' fields of :class:`Snapshot` (B rows; new arrays)."""
        n = len(self._boxes)
        center, vel = np.zeros((n, 3)), np.zeros((n, 3))
        for k, (spec, box) in enumerate(zip(self._config.obstacles, self._boxes, strict=True)):
            base_z = self.ground_height_m(*box.center_xy_m)
            center[k] = (*box.center_xy_m, base_z + 0.5 * spec.size_m[2])
            vel[k, :2] = box.vel_xy_mps
        touches = self._box_touch
        return {
            "box_center_m": center,
            "box_vel_mps": vel,
            "box_force_n": np.array([t.force_on_box_n for t in touches]).reshape(n, 3),
            "hand_point_m": np.array([t.hand_point_m for t in touches]).reshape(n, 3),
            "hands_on_box": np.array([t.hands_on_box for t in touches], dtype=bool),
            "box_penetration_m": np.array([t.penetration_m for t in touches], dtype=float),
        }

    def box_corners_m(self) -> list[np.ndarray]:
        """Each box's (8, 3) corners now, world frame (for renderers)."""
        return [
            box_corners_m(spec, box, self.ground_height_m(*box.center_xy_m))
            for spec, box in zip(self._config.obstacles, self._boxes, strict=True)
        ]


def inside_foot(turn_rad: float) -> int:
    """The index of the foot on the inside of a turn by ``turn_rad`` about world z: 0
    (left) for a turn to the left (positive), 1 (right) otherwise."""
    return 0 if turn_rad > 0 else 1


def _root_of(position_m: np.ndarray, rotation: np.ndarray) -> tuple[float, float, float]:
    """(x, y, heading) of an SRB frame: what the "root" anchor aligns."""
    return float(position_m[0]), float(position_m[1]), heading_rad(rotation)


def _same_but_terrain(config: SimConfig, other: SimConfig) -> bool:
    """Whether two configurations differ at most in their terrain."""
    return all(
        getattr(config, f.name) == getattr(other, f.name)
        for f in dataclasses.fields(SimConfig)
        if f.name != "terrain"
    )


def _perturbed(state: RigidBodyState, change: StatePerturbation) -> RigidBodyState:
    """``state`` turned by ``change.rotation_rad`` (world frame), its COM moved by
    ``change.position_m`` and its velocities changed.

    Raises:
        ValueError: a non-finite or mis-shaped entry (named).
    """
    for name, value in change._asdict().items():
        array = np.asarray(value, dtype=float)
        if array.shape != (3,) or not np.all(np.isfinite(array)):
            raise ValueError(f"reset perturbation {name} must be a finite 3-vector, got {value!r}")
    return RigidBodyState(
        state.position_m + np.asarray(change.position_m, dtype=float),
        so3_exp(np.asarray(change.rotation_rad, dtype=float)) @ state.rotation,
        state.linear_velocity_mps + change.linear_velocity_mps,
        state.angular_velocity_radps + change.angular_velocity_radps,
    )
