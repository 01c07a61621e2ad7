"""``SRBTrackEnv``: the Gymnasium shell around the SRB simulation and the tracking task.

The env holds no physics and no task maths: :class:`srb_env.sim.simulation.Simulation`
moves the SRB, its feet, the reference clock and pushes; :class:`srb_env.task.tracking.
TrackingTask` turns actions into the simulation's controls and reads observation, reward
and termination off it. The env adds spaces, seeding, the time limit, ``info`` and
rendering. See docs/architecture.md and docs/environment.md.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from srb_env.envs.rendering import FrameData, SrbRenderer
from srb_env.sim.config import SimConfig
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from srb_env.sim.simulation import Simulation, Snapshot, StepResult
from srb_env.task.action import ACTION_SCALE
from srb_env.task.config import DEFAULT_EPISODE_S, TaskConfig
from srb_env.task.randomize import EpisodeRandomization, EpisodeSample, sample_episode
from srb_env.task.tracking import TaskOutputs, TrackingTask

_SIM_FIELDS = frozenset(SimConfig.__dataclass_fields__)
_TASK_FIELDS = frozenset(TaskConfig.__dataclass_fields__)
#: What ``reset(options=...)`` takes: a start time, a heading command, the randomisation's
#: curriculum level, and any setting but the clip.
RESET_OPTIONS = (
    "reference_time_s",
    "heading_rad",
    "randomize_level",
    *sorted((_SIM_FIELDS - {"motion", "clip"}) | _TASK_FIELDS),
)


#: The task settings its kernels are bound to (a change builds a new ``TrackingTask``;
#: so does any change of the simulation's but a new terrain, whose compiled surface has
#: the same record type).
_TASK_BOUND = ("episode_s", "phase_params", "reward_weights", "action_scale")


def _refuse_setting(name: str) -> AttributeError:
    return AttributeError(
        f"{name} is part of the env's configuration: change it between episodes with "
        f"reset(options={{{name!r}: ...}})"
    )


class _Setting:
    """A read-only view of one configuration field on the env (a curriculum's
    ``set_attr`` gets an error saying how to change it, never a silently ignored value)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, env: SRBTrackEnv | None, owner: type) -> Any:
        if env is None:
            return self
        config = env.sim_config if self.name in _SIM_FIELDS else env.task_config
        return getattr(config, self.name)

    def __set__(self, env: SRBTrackEnv, value: Any) -> None:
        raise _refuse_setting(self.name)


class SRBTrackEnv(gym.Env):
    """Gymnasium env: PPO-style tracking of a reference SRB motion.

    Args:
        motion, clip, terrain, friction_mu, gravity_mps2, policy_hz, sim_hz, kp, kd, kp_yaw,
            kd_yaw, alpha, reference_anchor, steer_lead_deg, steer_inside_stance,
            path_pull_m, capture_gain, max_normal_force_n, qp_yaw_weight,
            takeoff_yaw_gain, qp_solver, obstacles: the simulation
            (:class:`srb_env.sim.config.SimConfig`).
        episode_s, phase_params, reward_weights, pushes, heading_commands, randomize,
            action_scale: the task (:class:`srb_env.task.config.TaskConfig`);
            ``randomize`` draws a terrain, pushes and reset noise at each reset
            (:mod:`srb_env.task.randomize`), ``action_scale`` (the authors' 0.2) is the
            action's multiplier after clipping.
        render_mode: None, or "rgb_array" for ``render()`` to return RGB frames
            (see :mod:`srb_env.envs.rendering`).

    Raises:
        ValueError, TypeError: a bad keyword; the message names it and lists the valid
            choices.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 60}

    clip = _Setting()
    friction_mu = _Setting()
    gravity_mps2 = _Setting()
    policy_hz = _Setting()
    sim_hz = _Setting()
    kp = _Setting()
    kd = _Setting()
    kp_yaw = _Setting()
    kd_yaw = _Setting()
    alpha = _Setting()
    reference_anchor = _Setting()
    steer_lead_deg = _Setting()
    steer_inside_stance = _Setting()
    path_pull_m = _Setting()
    capture_gain = _Setting()
    max_normal_force_n = _Setting()
    qp_yaw_weight = _Setting()
    takeoff_yaw_gain = _Setting()
    qp_solver = _Setting()
    obstacles = _Setting()
    episode_s = _Setting()
    phase_params = _Setting()
    reward_weights = _Setting()
    pushes = _Setting()
    heading_commands = _Setting()
    randomize = _Setting()
    action_scale = _Setting()

    def __init__(  # noqa: PLR0913 (the keywords are the env's public configuration)
        self,
        motion: str | Path = "walk",
        terrain: str | dict[str, Any] = "flat",
        friction_mu: float = 1.0,
        gravity_mps2: float = STANDARD_GRAVITY,
        policy_hz: float = 60.0,
        sim_hz: float = 120.0,
        kp: float | None = None,
        kd: float | None = None,
        episode_s: float = DEFAULT_EPISODE_S,
        alpha: float | None = None,
        phase_params: Any = None,
        reward_weights: Any = None,
        pushes: Any = None,
        render_mode: str | None = None,
        reference_anchor: str = "world",
        heading_commands: Any = None,
        steer_lead_deg: float = 0.0,
        qp_solver: str = "osqp",
        obstacles: Any = (),
        clip: dict[str, Any] | None = None,
        randomize: Any = None,
        action_scale: float = ACTION_SCALE,
        capture_gain: float = 0.0,
        max_normal_force_n: float | None = None,
        path_pull_m: float = 0.0,
        qp_yaw_weight: float = 1.0,
        kp_yaw: float | None = None,
        kd_yaw: float | None = None,
        steer_inside_stance: bool = False,
        takeoff_yaw_gain: float = 0.0,
    ):
        valid_modes = [None, *self.metadata["render_modes"]]
        if render_mode not in valid_modes:
            raise ValueError(f"render_mode {render_mode!r} not supported; valid: {valid_modes}")
        defaults = SimConfig()
        sim_config = SimConfig(
            motion=str(motion),
            clip=dict(clip or {}),
            terrain=terrain,
            friction_mu=friction_mu,
            gravity_mps2=gravity_mps2,
            policy_hz=policy_hz,
            sim_hz=sim_hz,
            kp=defaults.kp if kp is None else kp,
            kd=defaults.kd if kd is None else kd,
            kp_yaw=kp_yaw,
            kd_yaw=kd_yaw,
            alpha=defaults.alpha if alpha is None else alpha,
            reference_anchor=reference_anchor,
            steer_lead_deg=steer_lead_deg,
            steer_inside_stance=steer_inside_stance,
            path_pull_m=path_pull_m,
            capture_gain=capture_gain,
            max_normal_force_n=max_normal_force_n,
            qp_yaw_weight=qp_yaw_weight,
            takeoff_yaw_gain=takeoff_yaw_gain,
            qp_solver=qp_solver,
            obstacles=obstacles,
        )
        task_config = TaskConfig(
            episode_s,
            phase_params,
            reward_weights,
            pushes,
            heading_commands,
            randomize,
            action_scale,
        )
        self.simulation = Simulation(sim_config)
        self.task = TrackingTask(task_config, self.simulation)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": sim_config.policy_hz}
        self._renderer: SrbRenderer | None = None
        self._last: StepResult | None = None
        self._episode: EpisodeSample | None = None
        self._compiled: Any = None  # the compiled env step, bound at the first step_into
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.action_size,), np.float32)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, (self.task.observation_size,), np.float32
        )

    # ------------------------------------------------------------ configuration

    @property
    def sim_config(self) -> SimConfig:
        """The simulation's configuration in force."""
        return self.simulation.config

    @property
    def task_config(self) -> TaskConfig:
        """The task's configuration in force."""
        return self.task.config

    def config(self) -> dict[str, Any]:
        """Every keyword of this env as JSON values (lists, not tuples; what a rollout file
        stores): ``SRBTrackEnv(**env.config())`` builds the same env (render mode aside)."""
        return json.loads(json.dumps({**self.sim_config.to_dict(), **self.task_config.to_dict()}))

    @property
    def motion(self):
        """The clip (:class:`srb_env.motion.Motion`)."""
        return self.simulation.motion

    @property
    def ref(self):
        """The reference SRB motion (:class:`srb_env.reference.ReferenceSRB`)."""
        return self.simulation.ref

    @property
    def terrain(self):
        """The terrain in force (change it with ``reset(options={"terrain": ...})``)."""
        return self.simulation.terrain

    @terrain.setter
    def terrain(self, value: Any) -> None:
        raise _refuse_setting("terrain")

    def _configure(self, options: dict[str, Any]) -> None:
        """Apply the setting changes among reset ``options`` (validated first)."""
        sim_changes = {k: v for k, v in options.items() if k in _SIM_FIELDS}
        task_changes = {k: v for k, v in options.items() if k in _TASK_FIELDS}
        if not (sim_changes or task_changes):
            return
        sim_config = self.sim_config.replace(**sim_changes)
        task_config = self.task_config.replace(**task_changes)
        rebind = any(getattr(task_config, k) != getattr(self.task_config, k) for k in _TASK_BOUND)
        if sim_config != self.sim_config:
            rebind = rebind or set(sim_changes) != {"terrain"}
            self.simulation.configure(sim_config)
            self.metadata = {**self.metadata, "render_fps": sim_config.policy_hz}
            if self._renderer is not None:
                self._renderer.close()
                self._renderer = None
        if rebind:
            self.task = TrackingTask(task_config, self.simulation)
        else:  # what changed is read per step or at resets (a new terrain, pushes, ...)
            self.task.config = task_config

    # ------------------------------------------------------------ Gymnasium API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start on the reference state at a uniformly random phase (seeded by ``seed``).

        ``options`` may hold ``reference_time_s`` (start there instead; the random draw
        is still made, so the generator's stream does not depend on it), ``heading_rad``
        (a heading command from the start, rad about world z) and any setting of the
        simulation or the task but the clip (``terrain``, ``kp``, ``pushes``,
        ``friction_mu``, ``randomize``, ...), which stays in force for later episodes: a
        curriculum; ``randomize_level`` changes only the randomisation's level.

        With ``randomize`` set, the episode's terrain, pushes and reset noise are then
        drawn from ``np_random`` (after tau) and applied; ``info["randomization"]``
        holds the draw (:meth:`srb_env.task.randomize.EpisodeSample.to_dict`).

        Raises:
            ValueError: an unknown option (the valid ones are listed) or a bad value.
        """
        super().reset(seed=seed)
        tau = self.task.initial_reference_time_s(self.simulation, self.np_random)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid: {list(RESET_OPTIONS)}")
        tau = options.pop("reference_time_s", tau)
        heading = options.pop("heading_rad", None)
        if "randomize_level" in options:
            options["randomize"] = self._at_level(options.pop("randomize_level"), options)
        self._configure(options)
        self._episode = None
        perturbation = None
        spec = self.task_config.randomize
        if spec is not None:
            start_xy = self.simulation.start_position_m(tau)[:2]
            self._episode = sample_episode(spec, self.np_random, start_xy)
            self._configure(self._episode.settings())
            perturbation = self._episode.perturbation
        self.simulation.reset(tau, perturbation)
        self.task.reset(self.simulation, heading)
        self._last = None
        out = self.task.after_step(self.simulation)
        info = self._info(out)
        if self._episode is not None:
            info["randomization"] = self._episode.to_dict()
        return out.observation, info

    def _at_level(self, level: float, options: dict[str, Any]) -> Any:
        """The randomisation in force (or given among ``options``) at ``level``.

        Raises:
            ValueError: no randomisation to set the level of, or a bad level.
        """
        spec = options.get("randomize", self.task_config.randomize)
        if isinstance(spec, dict):
            spec = EpisodeRandomization.from_config(spec)
        if spec is None:
            raise ValueError("randomize_level: the env has no randomize setting to scale")
        return spec.at_level(level)

    def set_randomize_level(self, level: float) -> None:
        """The randomisation's curriculum level from the next reset on (auto-resets
        included; what a training curriculum calls through ``VecEnv.env_method``). The
        running episode is not changed: the randomisation is read at resets only.

        Raises:
            ValueError: no ``randomize`` setting, or a level outside [0, 1].
        """
        spec = self._at_level(level, {})
        self.task.config = self.task_config.replace(randomize=spec)

    @property
    def randomization(self) -> dict[str, Any] | None:
        """This episode's draw (JSON values; ``info["randomization"]`` at its reset), or
        None without ``randomize``."""
        return None if self._episode is None else self._episode.to_dict()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one policy step.

        Raises:
            RuntimeError: no reset yet.
            ValueError: NaN or infinite action entries (named), or a wrong shape.
        """
        sim = self.simulation
        control = self.task.before_step(action, sim, self.np_random)
        self._last = sim.step(control)
        out = self.task.after_step(sim)
        terminated = out.termination is not None
        truncated = not terminated and sim.steps >= self.task.episode_steps
        return out.observation, out.terms.reward, terminated, truncated, self._info(out)

    def step_into(
        self, action: np.ndarray, observation_out: np.ndarray, full_info: bool = False
    ) -> tuple[float, bool, bool, dict[str, Any]]:
        """:meth:`step` for a batched consumer: the observation is written into
        ``observation_out`` ((OBS_DIM,) float32, e.g. a row of a shared block) and the info
        is built only when needed.

        With ``qp_solver="box"`` the step is one compiled call
        (:mod:`srb_env.envs.compiled_step`, which lists what it supports; anything else
        takes :meth:`step`), the same trajectory as :meth:`step`'s bit for bit.

        Returns:
            (reward, terminated, truncated, info): the info is :meth:`step`'s when
            ``full_info``, at the episode's end or on the Python step; otherwise only
            ``qp_fallback``.

        Raises:
            As :meth:`step`.
        """
        compiled = self.compiled_step()
        if compiled is None:
            obs, reward, terminated, truncated, info = self.step(action)
            observation_out[:] = obs
            return reward, terminated, truncated, info
        reward, terminated, truncated = compiled.step(action, observation_out)
        if full_info or terminated or truncated:
            return reward, terminated, truncated, self.info_after_compiled_step()
        return reward, terminated, truncated, {"qp_fallback": compiled.qp_fallback}

    def info_after_compiled_step(self) -> dict[str, Any]:
        """:meth:`step`'s full info after a step of the compiled env step (built now)."""
        self._last = self._compiled.step_result()
        return self._info(self.task.after_step(self.simulation))

    def compiled_step(self) -> Any:
        """The compiled env step (:class:`srb_env.envs.compiled_step.CompiledEnvStep`)
        when the configuration in force supports it, else None (the module is imported,
        and its kernel compiled, on the box path only)."""
        if self.simulation.policy_step is None:
            return None
        if self._compiled is None:
            from srb_env.envs.compiled_step import CompiledEnvStep

            self._compiled = CompiledEnvStep(self)
        return self._compiled if self._compiled.supported() else None

    def _info(self, out: TaskOutputs) -> dict[str, Any]:
        sim = self.simulation
        now = sim.reference
        info: dict[str, Any] = {
            "phase_rad": now.phase_rad,
            "reference_time_s": sim.reference_time_s,
            "phase_rate_scale": sim.phase_rate,
            "reference_com_pos_m": sim.reference_com_pos_m(),
            "foot_contact": sim.feet.stance.copy(),
            "target_heading_rad": self.task.target_heading_rad(sim),
        }
        last = self._last
        if last is None:
            return info
        push_force, push_point = sim.push_in_last_step()
        info.update(
            contact_forces_n=last.contact.forces_n.copy(),
            contact_points_m=sim.contacts.points_m.copy(),
            contact_active=sim.contacts.active.copy(),
            qp_status=last.contact.status,
            qp_outcome=last.contact.outcome.value,
            qp_iterations=last.qp_iterations,
            qp_fallback=last.fallback,
            reward_terms=out.terms.as_dict(),
            push_force_n=push_force,
            push_point_m=push_point,
            termination_reason=out.termination,
        )
        return info

    def set_command(self, heading_rad: float | None) -> None:
        """Command the heading to face (rad about world z) from the next step on; None
        follows the reference's heading again (docs/steering.md)."""
        self.task.set_command(heading_rad)

    def play_reference(self, ref: Any, reference_time_s: float) -> None:
        """Track another reference SRB motion (:class:`srb_env.reference.ReferenceSRB`)
        from its time ``reference_time_s`` on, until the next reset: a transition between
        controllers (:meth:`srb_env.sim.simulation.Simulation.play`, docs/steering.md)."""
        self.simulation.play(ref, reference_time_s)

    def set_gains(
        self, kp: float, kd: float, kp_yaw: float | None = None, kd_yaw: float | None = None
    ) -> None:
        """The PD law's gains (the yaw row's: None is kp, kd) from the next step on, until
        the next reset (a controller's own gains during a transition;
        :meth:`srb_env.sim.simulation.Simulation.set_gains`)."""
        self.simulation.set_gains(kp, kd, kp_yaw, kd_yaw)

    def set_capture_gain(self, capture_gain: float) -> None:
        """The capture-point landing term's k from the next step on, until the next reset
        (a controller's own during a transition;
        :meth:`srb_env.sim.simulation.Simulation.set_capture_gain`)."""
        self.simulation.set_capture_gain(capture_gain)

    def set_takeoff_yaw_gain(self, takeoff_yaw_gain: float) -> None:
        """The take-off yaw rule's c from the next step on, until the next reset (a
        controller's own during a transition;
        :meth:`srb_env.sim.simulation.Simulation.set_takeoff_yaw_gain`)."""
        self.simulation.set_takeoff_yaw_gain(takeoff_yaw_gain)

    def set_path_pull(self, path_pull_m: float) -> None:
        """With the "body" anchor, the pull to the clip's path (m) from the next step on,
        until the next reset (:meth:`srb_env.sim.simulation.Simulation.set_path_pull`)."""
        self.simulation.set_path_pull(path_pull_m)

    def set_contact_limits(self, max_normal_force_n: float | None, qp_yaw_weight: float) -> None:
        """The contact QP's normal-force cap (N; None: none) and yaw weight from the next
        step on, until the next reset
        (:meth:`srb_env.sim.simulation.Simulation.set_contact_limits`)."""
        self.simulation.set_contact_limits(max_normal_force_n, qp_yaw_weight)

    def set_steering(self, lead_deg: float, inside_stance: bool = False) -> None:
        """The steer lead (deg) and its gate on the inside foot from the next step on,
        until the next reset (a controller's own during a transition;
        :meth:`srb_env.sim.simulation.Simulation.set_steering`)."""
        self.simulation.set_steering(lead_deg, inside_stance)

    def set_phase_params(self, params: Any) -> None:
        """The phase clock's parameters (a ``PhaseParams`` or a dict of its fields) from
        the next step on, until the next reset (a controller's own clock during a
        transition; :meth:`srb_env.task.tracking.TrackingTask.set_phase_params`)."""
        self.task.set_phase_params(params)

    def snapshot(self) -> Snapshot:
        """The simulation's state after the last step or reset (copies); what the rollout
        recorder, the evaluation loop and the renderer read."""
        return self.simulation.snapshot()

    def push(
        self, force_n: np.ndarray, duration_s: float, point_body_m: np.ndarray = (0.0, 0.0, 0.0)
    ) -> None:
        """Push the body by hand (see :meth:`srb_env.sim.simulation.Simulation.push`)."""
        self.simulation.push(force_n, duration_s, point_body_m)

    def render(self) -> np.ndarray | None:
        """The current frame as a (H, W, 3) uint8 RGB array (``render_mode="rgb_array"``).

        Returns None, with a warning, when the env was made without a render mode.
        """
        if self.render_mode is None:
            gym.logger.warn('render() needs render_mode="rgb_array" at construction')
            return None
        snap = self.snapshot()
        if self._renderer is None:
            body = self.simulation.body_params
            self._renderer = SrbRenderer(
                self.terrain, body.mass_kg, body.inertia_body_kgm2, body.gravity_mps2
            )
        return self._renderer.render(
            FrameData(
                com_pos_m=snap.com_pos_m,
                rotation=snap.rot,
                ref_com_pos_m=snap.reference_com_pos_m,
                ref_rotation=snap.reference.rot,
                foot_points_m=snap.contact_points_m,
                foot_stance=snap.contact,
                forces_n=snap.contact_force_n.reshape(-1, 3),
                push_force_n=snap.push_force_n,
                push_point_m=snap.push_point_m,
                time_s=snap.time_s,
                phase_rad=snap.phase_rad,
                box_corners_m=np.array(self.simulation.box_corners_m()).reshape(-1, 8, 3),
                box_force_n=snap.box_force_n,
                hand_point_m=snap.hand_point_m,
            )
        )

    def close(self) -> None:
        """Release the renderer's figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
