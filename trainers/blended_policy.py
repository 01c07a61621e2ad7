"""Transitions between learned controllers at run time, without additional training.

A *controller* is a shipped (or trained) policy with the clip and the PD gains it was
trained with (:class:`Controller`). :class:`BlendedController` drives one env with a
sequence of them: :meth:`BlendedController.start` blends the controller in force (A)
into another (B) from the next matched gait event (A's touch-down, at most a cycle
later) over ``blend_s`` seconds of reference time (0: a switch). During the blend

* the env plays the blended reference (:func:`srb_env.reference.blend.transition_reference`,
  through the env's public :meth:`~srb_env.envs.srb_track.SRBTrackEnv.play_reference`):
  A's and B's reference SRB motions aligned by phase, their contact timing blended as
  event-paired gait counters;
* each policy sees its own observation: the env's, with the phase and the target heading
  taken against its own clip (:func:`observation_against`), through its own normaliser;
  the actions are blended with the weight, and so are the PD gains (``set_gains``), the
  steer lead (``set_steering``; its gate on the inside foot is the controller's with
  the larger weight), the capture-point landing gain (``set_capture_gain``), the take-off
  yaw rule's gain (``set_takeoff_yaw_gain``) and the pull to the clip's path
  (``set_path_pull``); the phase clock (``set_phase_params``) and the contact QP's
  normal-force cap and yaw weight (``set_contact_limits``) are those of the controller
  with the larger weight;
* once the weight is 1 and the blended contacts agree with B's (at most a cycle of B
  later), the env plays B's clip, placed where the blend left it.

The maths is in :mod:`srb_env.reference.blend`; this class holds the run-time state only.

The controllers must share the settings that shape one simulation
(:data:`SHARED_SETTINGS`: the reference anchor, the rates, the feet's filter);
:func:`check_shared_settings` says which differ, and the caller either gives those
settings explicitly (every controller then runs with them, the others away from their
training setting) or uses controllers trained alike (walk_steer with root-anchored
run_steer, jump_steer). The PD gains, the steering, the phase clock, the capture gain,
the take-off yaw gain, the path pull and the contact limits go with each controller, as
its policy file names them: its training keywords plus any run-time setting a shipped
file adds, e.g. walk_steer's early-contact rule (:func:`run_together` applies any given
for all).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from srb_env.envs.registration import REGISTERED
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.reference.blend import (
    TRANSITION_LEAD_S,
    Placement,
    Transition,
    event_matched_start_s,
    place_reference,
    transition_reference,
)
from srb_env.reference.clip import load_clip
from srb_env.rollout_file import motion_meta
from srb_env.sim.config import (
    SimConfig,
    Steering,
    capture_s_per_sqrt_m,
    checked_setting,
    steering,
)
from srb_env.sim.simulation import Snapshot
from srb_env.sim.srb_sim import pd_gains
from srb_env.spatial import heading_rad, wrap_angle_one, yaw_of
from srb_env.task.config import phase_params
from srb_env.task.observation import OBS_NAMES
from srb_env.task.phase import PhaseParams
from trainers.policy import Policy

#: Settings every controller of one run must share (one simulation).
SHARED_SETTINGS = (
    "reference_anchor",
    "policy_hz",
    "sim_hz",
    "alpha",
)
_PHASE = OBS_NAMES.index("phase_cos")
_TARGET = OBS_NAMES.index("target_heading_cos")


def observation_against(obs: np.ndarray, phase_rad: float, target_rel_rad: float) -> np.ndarray:
    """The env's observation with the phase and the target heading (relative to the SRB's
    heading, rad) of another reference: entries 23-26 (docs/environment.md)."""
    out = np.array(obs, dtype=np.float32)
    out[_PHASE], out[_PHASE + 1] = math.cos(phase_rad), math.sin(phase_rad)
    out[_TARGET], out[_TARGET + 1] = math.cos(target_rel_rad), math.sin(target_rel_rad)
    return out


def run_settings(policy: Policy) -> dict[str, Any]:
    """The env settings a policy plays with: the defaults, its env id's registered
    keywords, its training keywords and its run-time keywords, each over the one before
    (``Policy.env_for``; ``phase_params`` as a full dict)."""
    env_id, kwargs = policy.env_for(None, {})
    merged = {**SimConfig().to_dict(), **REGISTERED.get(env_id, {}), **kwargs}
    merged["phase_params"] = phase_params(merged.get("phase_params"))._asdict()
    return merged


@dataclass(frozen=True, eq=False)
class Controller:
    """A policy with its clip's reference and the PD gains it was trained with.

    Attributes:
        name: the policy's name (as ``Policy.load`` takes it).
        policy: the policy.
        ref: its clip's reference SRB motion.
        kp, kd: its PD gains.
        kp_yaw, kd_yaw: its PD law's yaw-row gains (``kp``, ``kd`` unless it was trained
            with others).
        steering: its steer lead and gate (``steer_lead_deg``, ``steer_inside_stance``).
        phase_params: its phase clock (eq. 5 or the signed stride rule, the timing rules).
        capture_gain: its capture-point landing term's k (``capture_gain``).
        takeoff_yaw_gain: its take-off yaw rule's c (``takeoff_yaw_gain``).
        path_pull_m: its pull to the clip's path (m, ``path_pull_m``; the "body" anchor).
        max_normal_force_n: its contact QP's cap per point (N; None: none).
        qp_yaw_weight: its contact QP's yaw weight (``qp_yaw_weight``).
        settings: the settings it plays with (:func:`run_settings`).
    """

    name: str
    policy: Policy
    ref: ReferenceSRB
    kp: float
    kd: float
    kp_yaw: float
    kd_yaw: float
    steering: Steering
    phase_params: PhaseParams
    capture_gain: float
    takeoff_yaw_gain: float
    path_pull_m: float
    max_normal_force_n: float | None
    qp_yaw_weight: float
    settings: dict[str, Any]

    @property
    def gains(self) -> np.ndarray:
        """(4,) kp, kd, kp_yaw, kd_yaw, as ``set_gains`` takes them."""
        return np.array([self.kp, self.kd, self.kp_yaw, self.kd_yaw])

    @classmethod
    def load(cls, name: str, trust_pickle: bool = False) -> Controller:
        """The controller of a policy name or path (``Policy.load``'s).

        Raises:
            FileNotFoundError: no such policy (the message lists the shipped ones).
        """
        policy = Policy.load(name, trust_pickle)
        settings = run_settings(policy)
        ref = load_clip(settings["motion"], settings.get("clip")).ref
        gains = pd_gains(
            settings["kp"], settings["kd"], settings.get("kp_yaw"), settings.get("kd_yaw")
        )
        steer = steering(settings["steer_lead_deg"], settings["steer_inside_stance"])
        return cls(
            name,
            policy,
            ref,
            kp=gains.kp,
            kd=gains.kd,
            kp_yaw=gains.kp_yaw,
            kd_yaw=gains.kd_yaw,
            steering=steer,
            phase_params=phase_params(settings["phase_params"]),
            capture_gain=float(settings["capture_gain"]),
            takeoff_yaw_gain=float(settings["takeoff_yaw_gain"]),
            path_pull_m=float(settings["path_pull_m"]),
            max_normal_force_n=settings["max_normal_force_n"],
            qp_yaw_weight=float(settings["qp_yaw_weight"]),
            settings=settings,
        )

    def with_given(self, given: dict[str, Any]) -> Controller:
        """This controller run with the steer settings, the phase clock, the capture
        gain, the take-off yaw gain, the path pull and the contact limits of ``given`` (env
        keywords given for every controller of a plan, checked by the env they build) in
        place of its own.

        Raises:
            TypeError, ValueError: a bad steer setting, phase clock, capture gain or
                take-off yaw gain (named).
        """
        own = self.steering
        steer = steering(
            given.get("steer_lead_deg", own.lead_deg),
            given.get("steer_inside_stance", own.inside_stance),
        )
        clock = self.phase_params
        if "phase_params" in given:
            clock = phase_params(given["phase_params"])
        capture = given.get("capture_gain", self.capture_gain)
        capture_s_per_sqrt_m(capture, self.settings["gravity_mps2"])  # checked here
        takeoff = given.get("takeoff_yaw_gain", self.takeoff_yaw_gain)
        return dataclasses.replace(
            self,
            steering=steer,
            phase_params=clock,
            capture_gain=float(capture),
            takeoff_yaw_gain=checked_setting("takeoff_yaw_gain", takeoff),
            path_pull_m=given.get("path_pull_m", self.path_pull_m),
            max_normal_force_n=given.get("max_normal_force_n", self.max_normal_force_n),
            qp_yaw_weight=given.get("qp_yaw_weight", self.qp_yaw_weight),
        )


def differing_settings(controllers: list[Controller], given: set[str] = frozenset()) -> list[str]:
    """The :data:`SHARED_SETTINGS` not in ``given`` on which the controllers differ, each as
    ``"key: name value, name value"``."""
    differ = []
    for key in SHARED_SETTINGS:
        values = {c.name: c.settings.get(key) for c in controllers}
        if key not in given and len({repr(v) for v in values.values()}) > 1:
            differ.append(f"{key}: " + ", ".join(f"{n} {v!r}" for n, v in values.items()))
    return differ


def check_shared_settings(controllers: list[Controller], given: set[str]) -> None:
    """Raise unless the controllers agree on :data:`SHARED_SETTINGS` not in ``given``.

    Raises:
        ValueError: names each differing setting with every controller's value and how
            to run them together anyway.
    """
    differ = differing_settings(controllers, given)
    if differ:
        raise ValueError(
            "the controllers were trained with different settings ("
            + "; ".join(differ)
            + "). Give the setting in --env-kwargs to run them all with it (the others "
            "then run away from their training setting), or blend controllers trained "
            "alike (docs/steering.md)"
        )


def blended_settings(first: Controller, second: Controller, weight: float) -> Controller:
    """The settings ``first`` blended into ``second`` with the weight w of ``second``
    steps with: the PD gains, the steer lead, the capture gain, the take-off yaw gain
    and the path pull mixed with w; the steer gate, the phase clock and the contact
    limits of the controller with the larger weight (whose policy and clip the result
    carries, unused)."""

    def mixed(a: Any, b: Any) -> Any:
        return (1 - weight) * a + weight * b

    larger = first if weight < 0.5 else second
    kp, kd, kp_yaw, kd_yaw = mixed(first.gains, second.gains).tolist()
    lead_deg = mixed(first.steering.lead_deg, second.steering.lead_deg)
    return dataclasses.replace(
        larger,
        kp=kp,
        kd=kd,
        kp_yaw=kp_yaw,
        kd_yaw=kd_yaw,
        steering=Steering(lead_deg, larger.steering.inside_stance),
        capture_gain=mixed(first.capture_gain, second.capture_gain),
        takeoff_yaw_gain=mixed(first.takeoff_yaw_gain, second.takeoff_yaw_gain),
        path_pull_m=mixed(first.path_pull_m, second.path_pull_m),
    )


def run_together(controllers: list[Controller], given: dict[str, Any]) -> list[Controller]:
    """The controllers of one plan, checked to share :data:`SHARED_SETTINGS` not in
    ``given`` (the env keywords given for all of them), each with the steer settings, the
    phase clock, the capture gain, the take-off yaw gain, the path pull and the contact
    limits of ``given`` in place of its own (:meth:`Controller.with_given`).

    Raises:
        ValueError: as :func:`check_shared_settings`.
    """
    check_shared_settings(controllers, set(given))
    return [c.with_given(given) for c in controllers]


@dataclass(frozen=True)
class _Blend:
    """A transition in progress: from ``source`` into ``target``."""

    source: int
    target: int
    ref_a: ReferenceSRB
    ref_b: ReferenceSRB
    table: ReferenceSRB
    timing: Transition


class BlendedController:
    """Runs controllers on one SRBTrack env, blending between them (module docstring).

    Args:
        env: the env (unwrapped ``SRBTrackEnv``); built for ``controllers[0]``'s clip.
        controllers: the controllers; the first is in force after each :meth:`reset`.

    Raises:
        ValueError: the env plays another clip than the first controller's.
    """

    def __init__(self, env: Any, controllers: list[Controller]):
        if not controllers:
            raise ValueError("BlendedController needs at least one controller")
        if env.ref.key != controllers[0].ref.key:
            raise ValueError(
                f"the env plays clip {env.ref.name!r}, the first controller "
                f"{controllers[0].name!r} was trained on {controllers[0].ref.name!r}"
            )
        self.env = env
        self.controllers = list(controllers)
        self.reset()

    def index(self, name: str) -> int:
        """The index of the controller called ``name``.

        Raises:
            ValueError: no such controller (the known ones are listed).
        """
        names = [c.name for c in self.controllers]
        if name not in names:
            raise ValueError(f"controller {name!r} is not one of {names}")
        return names.index(name)

    def add(self, controller: Controller) -> int:
        """Offer one more controller to blend into; returns its index (the others keep
        theirs, so a recording's ``controller`` indices stay valid).

        Raises:
            ValueError: a controller of that name is there already.
        """
        if any(c.name == controller.name for c in self.controllers):
            raise ValueError(f"controller {controller.name!r} is already offered")
        self.controllers.append(controller)
        return len(self.controllers) - 1

    def reset(self) -> None:
        """After the env's reset: the first controller on the env's own clip."""
        self.active = 0
        self._ref = self.env.ref  # the clip in force, placed where the env plays it
        self._blend: _Blend | None = None
        self._pending: tuple[int, float, float, float] | None = None  # B, blend, tau_A0, tau_B0

    @property
    def blending(self) -> bool:
        """A blend is in progress."""
        return self._blend is not None

    @property
    def in_transition(self) -> bool:
        """A transition waits for its gait event or is blending."""
        return self._pending is not None or self._blend is not None

    @property
    def target(self) -> int:
        """The controller in force once the transition under way hands over (the active
        one when there is none)."""
        if self._pending is not None:
            return self._pending[0]
        return self._blend.target if self._blend is not None else self.active

    def start(self, name: str, blend_s: float) -> None:
        """Blend from the controller in force into ``name`` over ``blend_s`` seconds of
        reference time (0: switch), from the next matched gait event
        (:func:`~srb_env.reference.blend.event_matched_start_s`: A's next touch-down, at
        most a cycle of A later); a blend in progress is finished first (its target takes
        over as it stands), one still waiting for its event is replaced.

        Raises:
            ValueError: an unknown controller, or a negative or non-finite ``blend_s``.
        """
        target = self.index(name)
        if not (math.isfinite(blend_s) and blend_s >= 0):
            raise ValueError(f"blend_s must be finite and >= 0, got {blend_s}")
        self._pending = None
        if self._blend is not None:
            self._finish()
        if target == self.active:
            return
        now = self.env.snapshot().reference_time_s
        start_a, start_b = event_matched_start_s(self._ref, self.controllers[target].ref, now)
        self._pending = (target, blend_s, start_a, start_b)
        self._start_when_due(now)

    def _start_when_due(self, time_a_s: float) -> None:
        """Start the waiting transition once A's reference time ``time_a_s`` has reached
        its start (half a policy step early at most); B's start moves with any overshoot."""
        target, blend_s, start_a, start_b = self._pending
        if time_a_s < start_a - 0.5 / self.env.policy_hz:
            return
        self._pending = None
        ref_a, ref_b = self._ref, self.controllers[target].ref
        start_b += (time_a_s - start_a) * ref_b.duration_s / ref_a.duration_s
        placed = place_reference(ref_b, Placement.aligning(ref_a, time_a_s, ref_b, start_b))
        timing = Transition(ref_a.duration_s, ref_b.duration_s, time_a_s, start_b, blend_s)
        if blend_s == 0:
            self._enter(target, placed, start_b)
            return
        table = transition_reference(ref_a, placed, timing)
        self._blend = _Blend(self.active, target, ref_a, placed, table, timing)
        self.env.play_reference(table, TRANSITION_LEAD_S)

    def _enter(self, target: int, placed: ReferenceSRB, time_s: float) -> None:
        """Controller ``target`` in force alone, its clip ``placed``, from ``time_s``."""
        self.active, self._ref, self._blend = target, placed, None
        self.env.play_reference(placed, time_s)
        self._step_as(self.controllers[target])

    def _step_as(self, controller: Controller) -> None:
        """The env steps with ``controller``'s settings from the next step on: its PD
        gains, steering, phase clock, capture gain, take-off yaw gain, path pull and
        contact limits."""
        self.env.set_gains(*controller.gains.tolist())
        self.env.set_steering(*controller.steering)
        self.env.set_phase_params(controller.phase_params)
        self.env.set_capture_gain(controller.capture_gain)
        self.env.set_takeoff_yaw_gain(controller.takeoff_yaw_gain)
        self.env.set_path_pull(controller.path_pull_m)
        self.env.set_contact_limits(controller.max_normal_force_n, controller.qp_yaw_weight)

    def _finish(self) -> None:
        blend = self._blend
        _, time_b = blend.timing.clip_times_s(self._progress_s(self.env.snapshot()))
        self._enter(blend.target, blend.ref_b, float(time_b))

    @staticmethod
    def _progress_s(snap: Snapshot) -> float:
        """u: reference time since the blend started."""
        return snap.reference_time_s - TRANSITION_LEAD_S

    def state(self) -> tuple[tuple[int, int], float, tuple[float, float]]:
        """What is in force now: (A, B) controller indices, the weight of B, and each
        clip's own reference time (one controller alone: (i, i), 0, (tau, tau))."""
        return self.state_at(self.env.snapshot())

    def state_at(self, snap: Snapshot) -> tuple[tuple[int, int], float, tuple[float, float]]:
        """:meth:`state` at the env's snapshot ``snap`` (taken since the last step)."""
        tau = snap.reference_time_s
        if self._blend is None:
            return (self.active, self.active), 0.0, (tau, tau)
        blend, u = self._blend, self._progress_s(snap)
        time_a, time_b = blend.timing.clip_times_s(u)
        weight = float(blend.timing.weight(u))
        return (blend.source, blend.target), weight, (float(time_a), float(time_b))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action for the env's observation ``obs`` (blended during a transition);
        during a blend also sets the blended PD gains, steer lead, capture gain and path
        pull, and the phase clock and contact limits of the controller with the larger
        weight, for the coming step."""
        action_dim = self.env.action_space.shape[0]
        if self._blend is None:
            return self.controllers[self.active].policy(obs, action_dim)
        blend, snap = self._blend, self.env.snapshot()
        (a, b), weight, (time_a, time_b) = self.state_at(snap)
        # the env's reference is the transition clip turned by its anchor; each clip's
        # heading is turned the same way
        played = sample_reference(blend.table, snap.reference_time_s).rot[0]
        turn = snap.reference.yaw_rad - float(yaw_of(played))
        actions = []
        for index, ref, time_s in ((a, blend.ref_a, time_a), (b, blend.ref_b, time_b)):
            target = self._target_rel(
                snap, float(yaw_of(sample_reference(ref, time_s).rot[0])) + turn
            )
            own = observation_against(obs, float(ref.phase(time_s)), target)
            actions.append(self.controllers[index].policy(own, action_dim))
        self._step_as(blended_settings(self.controllers[a], self.controllers[b], weight))
        return ((1 - weight) * actions[0] + weight * actions[1]).astype(np.float32)

    def _target_rel(self, snap: Snapshot, clip_heading_rad: float) -> float:
        """The target heading relative to the SRB's: the command, else the clip's heading
        (``clip_heading_rad``, moved as the env moves its reference)."""
        command = self.env.task.heading_command_rad
        target = clip_heading_rad if command is None else command
        return wrap_angle_one(target - heading_rad(snap.rot))

    def after_step(self) -> None:
        """After the env's step: start a waiting transition at its gait event; hand over
        to B once the blend is over and the blended contacts agree with B's (or the
        transition clip ends)."""
        if self._pending is not None:
            self._start_when_due(self.env.snapshot().reference_time_s)
            return
        blend = self._blend
        if blend is None:
            return
        snap = self.env.snapshot()
        u = self._progress_s(snap)
        if u < blend.timing.blend_s:
            return
        _, time_b = blend.timing.clip_times_s(u)
        own = sample_reference(blend.ref_b, float(time_b)).contact[0]
        if np.array_equal(own, snap.contact) or u >= blend.timing.blend_s + blend.timing.period_b_s:
            self._finish()

    def controllers_meta(self) -> list[dict[str, Any]]:
        """Per controller, what a rollout file records: its policy and its clip."""
        out = []
        for c in self.controllers:
            motion = load_clip(c.settings["motion"], c.settings.get("clip")).motion
            out.append({"policy": c.name, "motion": motion_meta(motion, c.ref)})
        return out
