"""``LiveSession``: one SRB character driven live (controller, heading, pushes, terrain).

The session is the only owner of the env and is driven from one thread (the app's
simulation thread): the page's requests are checked here (:class:`LiveInputError` with a
message for the page) and applied between steps. A controller is a shipped policy on
its training env (``Policy.env_for``) with the live settings: no scheduled pushes or
random heading commands, an episode as long as the session, the chosen terrain.

Switching controllers blends by default: the character goes on where it is, and the
env in force blends the new controller in over :attr:`LiveSession.blend_s` seconds of
reference time (``trainers.blended_policy.BlendedController``: both clips on one phase,
each policy on its own observation, actions and PD gains blended with the weight; the
env's ``play_reference`` / ``set_gains``). A switch asked during a blend starts when that
blend hands over (the latest asked wins): a format-4 rollout records two controllers and
one weight per step, so a mix of three could be neither recorded nor retargeted, and
ending the blend at once would jump the reference. A blend of 0 s, a terrain or box
change and a fall restart a controller on its own env through
:attr:`LiveSession.transition` (a :class:`Transition`; the default :class:`HardSwitch`
starts its clip at phase 0 on its reset state).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from mmik.deltas import Deltas, load_deltas
from mmik.stream import StreamingRetargeter
from srb_env.envs.srb_track import SRBTrackEnv
from srb_env.locations import policies_dir
from srb_env.reference.clip import load_clip
from srb_env.sim.simulation import Snapshot
from srb_env.spatial import heading_rad
from srb_env.wrappers import RolloutRecorder
from trainers import blended_policy
from trainers.blended_policy import BlendedController, differing_settings
from trainers.envs import make_env
from trainers.policy import Policy, shipped_policies
from trainers.rollout import DEFAULT_BLEND_S

#: Controllers offered first (shipped policies; any other shipped one is offered after).
CONTROLLERS = ("walk_steer", "walk", "run", "jump")
#: The page's terrains: the env's terrain settings.
TERRAINS: dict[str, dict[str, Any]] = {
    "flat": {"kind": "flat"},
    "heightfield": {"kind": "heightfield", "amplitude_m": 0.15, "feature_size_m": 3.0},
    "slope": {"kind": "slope", "angle_deg": 5.0},
    "stairs": {"kind": "stairs", "rise_m": 0.1, "run_m": 0.35, "start_m": 1.5},
}
#: The box the page can put ahead of the character: its masses (kg) on friction 0.5
#: (docs/objects.md); None: no box.
BOX_MASSES_KG = (5.0, 10.0, 20.0, 40.0)
#: A live episode never truncates within a session (s).
LIVE_EPISODE_S = 1.0e6
#: Limits of a push from the page.
MAX_PUSH_N = 1000.0
PUSH_DURATION_RANGE_S = (0.01, 2.0)
MAX_PUSH_POINT_M = 0.5
#: Longest blend of a switch (s of reference time); 0 is a hard switch. The page starts
#: at ``DEFAULT_BLEND_S`` (0.5 s: plans' default, the better of the two blends measured
#: in docs/steering.md).
MAX_BLEND_S = 5.0
#: Steps of plot history (10 s at 60 Hz).
HISTORY_STEPS = 600
#: The recording restarts past this many steps (10 min at 60 Hz), to bound its memory.
MAX_RECORDED_STEPS = 36_000


class LiveInputError(ValueError):
    """A request from the page that cannot be applied; the message says why."""


def live_controllers() -> list[str]:
    """Shipped policies the page offers, ``CONTROLLERS`` first."""
    shipped = [n for n in shipped_policies() if (policies_dir() / n / "deltas.npz").is_file()]
    return [n for n in CONTROLLERS if n in shipped] + [n for n in shipped if n not in CONTROLLERS]


@dataclass(eq=False)
class Controller:
    """A shipped policy on its live env (recorded), with its MMIK deltas.

    Attributes:
        name: the shipped policy's name.
        policy: its ``obs -> action``.
        env: its env wrapped in the rollout recorder (which records ``driver``'s state).
        deltas: its eq. 6-8 deltas (``assets/policies/<name>/deltas.npz``).
        steerable: whether heading commands steer it (root anchor with a steer lead,
            docs/steering.md); the others follow their clip's heading.
        driver: what acts on the env: this policy (controller 0), or a blend into or the
            run of another controller (added on the first blend into it).
    """

    name: str
    policy: Policy
    env: RolloutRecorder
    deltas: Deltas
    steerable: bool
    driver: BlendedController

    @property
    def base(self) -> SRBTrackEnv:
        return self.env.unwrapped

    @property
    def action_size(self) -> int:
        return int(self.env.action_space.shape[0])


def world_options(terrain: str, box_mass_kg: float | None) -> dict[str, Any]:
    """The env settings of a page's world: a key of ``TERRAINS`` and an optional box."""
    box = [] if box_mass_kg is None else [{"kind": "box", "mass_kg": box_mass_kg}]
    return {"terrain": TERRAINS[terrain], "obstacles": box}


def build_controller(name: str, world: dict[str, Any]) -> Controller:
    """The controller of shipped policy ``name`` in ``world`` (``world_options``).

    Raises:
        LiveInputError: not a shipped policy with deltas (the valid names are listed).
    """
    if name not in live_controllers():
        raise LiveInputError(f"controller {name!r}: choose one of {live_controllers()}")
    own = blended_policy.Controller.load(name)
    policy = own.policy
    env_id, kwargs = policy.env_for(None, {})
    kwargs = {
        **kwargs,
        "episode_s": LIVE_EPISODE_S,
        **world,
        "pushes": None,
        "heading_commands": None,
        "randomize": None,  # the page's world, not a training draw (walk_env)
    }
    steerable = kwargs.get("reference_anchor") == "root" and kwargs.get("steer_lead_deg", 0) > 0
    inner = make_env(env_id, kwargs)
    driver = BlendedController(inner.unwrapped, [own])
    env = RolloutRecorder(inner, policy=name, controllers=driver)
    deltas = load_deltas(policies_dir() / name / "deltas.npz")
    return Controller(name, policy, env, deltas, steerable, driver)


class Transition(Protocol):
    """How a controller takes over from another: start ``new`` (its env reset or moved)
    and return its first observation. ``old`` is None at the session's start."""

    def __call__(
        self, old: Controller | None, new: Controller, heading_rad: float | None
    ) -> np.ndarray: ...


class HardSwitch:
    """The new controller starts on its clip at phase 0 (its reset state, at the clip's
    start position), facing the commanded heading if it is steerable."""

    def __call__(
        self, old: Controller | None, new: Controller, heading_rad: float | None
    ) -> np.ndarray:
        options: dict[str, Any] = {"reference_time_s": 0.0}
        if new.steerable and heading_rad is not None:
            options["heading_rad"] = heading_rad
        obs, _ = new.env.reset(seed=0, options=options)
        new.driver.reset()
        return obs


class StepReport(NamedTuple):
    """What one live step did.

    Attributes:
        snapshot: the state after the step.
        info: the env's info.
        fell: the termination reason when the character fell (it was then restarted).
        note: what the page should say (a switch asked during the blend began, and how).
    """

    snapshot: Snapshot
    info: dict[str, Any]
    fell: str | None
    note: str | None = None


class LiveSession:
    """The live character (module docstring). Drive it from one thread.

    Args:
        controller: a name of :func:`live_controllers`.
        terrain: a key of ``TERRAINS``.
    """

    def __init__(self, controller: str = "walk_steer", terrain: str = "flat"):
        self.terrain_name = self._check_terrain(terrain)
        self.box_mass_kg: float | None = None
        self.transition: Transition = HardSwitch()
        self.heading_command_rad: float | None = None
        self.blend_s = DEFAULT_BLEND_S
        #: The switch asked during a blend, started when it hands over (None: none).
        self.pending: str | None = None
        #: Per step: time, speed, heading, command, phase, blend weight (nan: no blend).
        self.history: deque[tuple[float, ...]] = deque(maxlen=HISTORY_STEPS)
        self._controllers: dict[str, Controller] = {}
        self._retargeters: dict[tuple[str, str], StreamingRetargeter] = {}
        self._in_world: dict[str, tuple[str, float | None]] = {}
        self.controller: Controller | None = None
        self.switches = 0
        self.restarts = 0
        self._restart_as(controller)

    # ------------------------------------------------------------ requests

    @staticmethod
    def _check_terrain(name: str) -> str:
        if name not in TERRAINS:
            raise LiveInputError(f"terrain {name!r}: choose one of {sorted(TERRAINS)}")
        return name

    def set_blend(self, blend_s: float) -> None:
        """Blend the next switches over ``blend_s`` seconds of reference time (0: a hard
        switch, the new controller restarting on its clip).

        Raises:
            LiveInputError: not a number from 0 to ``MAX_BLEND_S``.
        """
        if not (_finite_number(blend_s) and 0 <= blend_s <= MAX_BLEND_S):
            raise LiveInputError(
                f"blend {blend_s!r} s: give 0 (a hard switch) to {MAX_BLEND_S:g} s"
            )
        self.blend_s = float(blend_s)

    @property
    def mix(self) -> tuple[tuple[int, int], float, tuple[float, float]]:
        """The controllers in force (``BlendedController.state()``: indices into
        ``controller.driver.controllers``, the weight of B, each clip's own time)."""
        return self.controller.driver.state()

    @property
    def active(self) -> str:
        """The controller in force; during a blend the one blended into."""
        driver = self.controller.driver
        return driver.controllers[driver.target].name

    @property
    def blend_weight(self) -> float | None:
        """The weight of the controller blended into (0 to 1), None with no blend."""
        return self.mix[1] if self.controller.driver.in_transition else None

    @property
    def clip_name(self) -> str:
        """The clip played: ``"A->B"`` during a transition (waiting for its gait event,
        then blending)."""
        driver = self.controller.driver
        (a, _), _, _ = self.mix
        names = [driver.controllers[i].ref.name for i in (a, driver.target)]
        return f"{names[0]}->{names[1]}" if driver.in_transition else names[1]

    def switch(self, name: str) -> str | None:
        """Hand over to controller ``name``: a blend over :attr:`blend_s` from where the
        character is, or with a blend of 0 a hard switch through :attr:`transition`.
        During a blend a blended switch waits for it to hand over (module docstring;
        asking for the blend's own target again drops the wait). Returns what the page
        should say, if anything.

        Raises:
            LiveInputError: an unknown controller.
        """
        if name not in live_controllers():
            raise LiveInputError(f"controller {name!r}: choose one of {live_controllers()}")
        if self.blend_s == 0:
            self.pending = None
            if name != self.active or self.controller.driver.in_transition:
                self._restart_as(name)
            return None
        if self.controller.driver.in_transition:
            target = self.active
            self.pending = None if name == target else name
            if self.pending is None:
                return None
            return f"{name} blends in once the blend into {target} has handed over"
        self.pending = None
        return None if name == self.active else self._blend_into(name)

    def _blend_into(self, name: str) -> str | None:
        """Start the blend from the controller in force into ``name`` on the env in force."""
        driver = self.controller.driver
        try:
            index = driver.index(name)
        except ValueError:
            index = driver.add(blended_policy.Controller.load(name))
        driver.start(name, self.blend_s)
        self.switches += 1
        differ = differing_settings([driver.controllers[0], driver.controllers[index]])
        if not differ:
            return None
        keys = ", ".join(entry.split(":")[0] for entry in differ)
        return (
            f"{name} runs on {driver.controllers[0].name}'s simulation settings ({keys} "
            "differ from its training; docs/steering.md)"
        )

    def restart(self) -> None:
        """Restart the controller in force on its own env (a hard switch)."""
        self._restart_as(self.active)

    def _restart_as(self, name: str) -> None:
        """A hard switch to ``name`` through :attr:`transition`.

        Raises:
            LiveInputError: an unknown controller.
        """
        world = (self.terrain_name, self.box_mass_kg)
        new = self._controllers.get(name)
        if new is None:
            new = self._controllers[name] = build_controller(name, world_options(*world))
        elif self._in_world[name] != world:
            new.env.reset(options=world_options(*world))
        self._in_world[name] = world
        old, self.controller = self.controller, new
        self._obs = self.transition(old, new, self.heading_command_rad)
        self.pending = None
        self.switches += 1
        self.restarts += 1
        self.history.clear()
        self.retargeter.reset()

    def set_terrain(self, name: str) -> None:
        """Put the character on terrain ``name`` (the controller restarts on it).

        Raises:
            LiveInputError: an unknown terrain.
        """
        self.terrain_name = self._check_terrain(name)
        self.restart()

    def set_box(self, mass_kg: float | None) -> None:
        """Put a box of ``mass_kg`` (one of ``BOX_MASSES_KG``) ahead of the character, or
        none (None); the controller restarts with it.

        Raises:
            LiveInputError: another mass.
        """
        if mass_kg is not None and mass_kg not in BOX_MASSES_KG:
            raise LiveInputError(f"box mass {mass_kg!r} kg: choose one of {BOX_MASSES_KG} or none")
        self.box_mass_kg = None if mass_kg is None else float(mass_kg)
        self.restart()

    def set_heading(self, heading_deg: float) -> None:
        """Command the world heading ``heading_deg`` (degrees about z, any value, wrapped).

        Raises:
            LiveInputError: not a finite number.
        """
        if not _finite_number(heading_deg):
            raise LiveInputError(f"heading {heading_deg!r}: give a finite number of degrees")
        self.heading_command_rad = math.remainder(math.radians(heading_deg), 2 * math.pi)
        if self.controller.steerable:
            self.controller.base.set_command(self.heading_command_rad)

    def push(
        self, force_n: float, duration_s: float, yaw_deg: float, point_body_m: Any
    ) -> np.ndarray:
        """Push horizontally with ``force_n`` for ``duration_s`` towards world heading
        ``yaw_deg`` at ``point_body_m`` (3,) in the body frame (m, from the COM), from the
        next step on; returns the force vector (N).

        Raises:
            LiveInputError: a value out of range (named, with its range).
        """
        if not (_finite_number(force_n) and 0 < force_n <= MAX_PUSH_N):
            raise LiveInputError(f"push force {force_n!r} N: give 0 < force <= {MAX_PUSH_N:g}")
        low, high = PUSH_DURATION_RANGE_S
        if not (_finite_number(duration_s) and low <= duration_s <= high):
            raise LiveInputError(f"push duration {duration_s!r} s: give {low:g} to {high:g} s")
        if not _finite_number(yaw_deg):
            raise LiveInputError(f"push direction {yaw_deg!r}: give a finite number of degrees")
        point = np.asarray(point_body_m, dtype=float) if _numbers(point_body_m) else None
        if point is None or point.shape != (3,) or np.abs(point).max() > MAX_PUSH_POINT_M:
            raise LiveInputError(
                f"push point {point_body_m!r}: give 3 numbers within "
                f"+-{MAX_PUSH_POINT_M:g} m of the COM (body frame)"
            )
        yaw = math.radians(yaw_deg)
        force = force_n * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        self.controller.base.push(force, duration_s, point)
        return force

    # ------------------------------------------------------------ stepping

    @property
    def retargeter(self) -> StreamingRetargeter:
        """The streaming MMIK of the env in force on the terrain in force, with the clips
        of every controller its driver offers."""
        key = (self.controller.name, self.terrain_name)
        found = self._retargeters.get(key)
        if found is None:
            base = self.controller.base
            found = self._retargeters[key] = StreamingRetargeter(
                base.motion, base.ref, self.controller.deltas, base.terrain.config()
            )
        for other in self.controller.driver.controllers[len(found.clips) :]:
            motion = load_clip(other.settings["motion"], other.settings.get("clip")).motion
            found.add_clip(
                motion, other.ref, load_deltas(policies_dir() / other.name / "deltas.npz")
            )
        return found

    def step(self) -> StepReport:
        """One policy step; a fall restarts the controller in force (reported in
        ``fell``); a switch waiting for the blend starts once it has handed over."""
        c = self.controller
        if c.env.recorded_steps >= MAX_RECORDED_STEPS:
            c.env.restart()
        action = c.driver(self._obs)
        self._obs, _, terminated, truncated, info = c.env.step(action)
        snap = c.base.snapshot()
        self._note(snap, info)  # the step as recorded: before a handover
        c.driver.after_step()
        fell = info.get("termination_reason") if terminated else None
        note = None
        if terminated or truncated:
            self.restart()
        elif self.pending is not None and not c.driver.in_transition:
            name, self.pending = self.pending, None
            extra = self.switch(name)
            note = f"{name} takes over (asked during the blend)" + (f"; {extra}" if extra else "")
        return StepReport(snap, info, fell, note)

    def _note(self, snap: Snapshot, info: dict[str, Any]) -> None:
        speed = float(np.hypot(snap.lin_vel_mps[0], snap.lin_vel_mps[1]))
        command = info.get("target_heading_rad", math.nan)
        (_, b), weight, (_, time_b) = self.controller.driver.state_at(snap)
        # the shared phase (the clips are aligned by phase), not the blend clip's own
        phase = float(self.controller.driver.controllers[b].ref.phase(time_b))
        blend = weight if self.controller.driver.in_transition else math.nan
        self.history.append(
            (snap.time_s, speed, heading_rad(snap.rot), float(command), phase, blend)
        )

    def full_body(self, snap: Snapshot) -> np.ndarray:
        """(nq,) the full-body pose for ``snap``, the state after the last step (MMIK,
        warm-started from the last one, following a blend; feed one every
        ``retargeter.dt_s`` of simulated time)."""
        # the mix now (after a handover the clip time is B's, not the blend clip's)
        q, _ = self.retargeter.step(snap, self.mix)
        return q

    def snapshot(self) -> Snapshot:
        return self.controller.base.snapshot()


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _numbers(value: Any) -> bool:
    try:
        return all(_finite_number(float(v)) for v in value)
    except (TypeError, ValueError):
        return False
