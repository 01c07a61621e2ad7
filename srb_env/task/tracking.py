"""``TrackingTask``: the paper's task on top of the simulation, as hooks the env calls.

Per policy step (dm_control's split: the simulation moves, the task interprets):

* :meth:`TrackingTask.before_step` turns the policy's action into the simulation's
  :class:`~srb_env.sim.substep.Control`: the action validated, clipped and scaled
  (:mod:`srb_env.task.action`), the velocity offsets rotated into the world, the phase
  rate of eq. 5 and the contact-timing rule (:mod:`srb_env.task.phase`); it also starts
  the pushes the schedule has due (:mod:`srb_env.task.push`).
* :meth:`TrackingTask.after_step` reads the new state: the observation
  (:mod:`srb_env.task.observation`), the reward (:mod:`srb_env.task.reward`) and the
  termination rules (:mod:`srb_env.task.termination`).

A task variant (another reward, commands such as a target heading) is another task
class with the same hooks; the simulation and the env shell stay as they are.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from srb_env.compiled import specialise
from srb_env.sim.simulation import Simulation
from srb_env.sim.substep import Control
from srb_env.spatial import heading_rad as heading_rad_of
from srb_env.task.action import ACTION_DIM, scale_action, velocity_offset_world
from srb_env.task.commands import HeadingSchedule
from srb_env.task.config import TaskConfig, phase_params
from srb_env.task.observation import OBS_DIM
from srb_env.task.outputs import step_outputs
from srb_env.task.phase import PhaseInputs, PhaseParams, phase_inputs, phase_rate
from srb_env.task.reward import RewardTerms
from srb_env.task.termination import termination_reason


class TaskOutputs(NamedTuple):
    """What the task reads off the simulation after a step.

    Attributes:
        observation: (OBS_DIM,) float32.
        terms: the reward and its parts.
        termination: why the episode ends now ("com_too_low", "com_too_high",
            "tilted"), or None.
    """

    observation: np.ndarray
    terms: RewardTerms
    termination: str | None


class TrackingTask:
    """Tracking of the reference SRB motion (supplement sections 1-2 and 5).

    Args:
        config: what the task rewards and when episodes end.
        sim: the simulation it reads (its records are bound once here).
    """

    observation_size = OBS_DIM
    action_size = ACTION_DIM

    def __init__(self, config: TaskConfig, sim: Simulation):
        self.config = config
        self._phase_params = config.phase_params
        self._heading_command_rad: float | None = None
        self._next_command_step: int | None = None  # drawn at the episode's first step
        self.bind(sim)

    def bind(self, sim: Simulation) -> None:
        """Bind the task's kernels to ``sim``'s records (after it was configured)."""
        sim_config = sim.config
        self._episode_steps = max(1, round(self.config.episode_s * sim_config.policy_hz))
        self._offsets_m = np.ascontiguousarray(sim.ref.contact_offsets_m, dtype=float)
        self._outputs = specialise(
            step_outputs,
            sim.body,
            sim.feet.record,
            sim.clock.state_template(),
            np.zeros(3),
            0.0,
            self._offsets_m,
            sim.terrain.surface,
            self.config.reward_weights,
        )
        self._phase_rate = specialise(
            phase_rate,
            PhaseInputs(np.zeros(3), 0.0, np.zeros(2), 0.0, 0.0, 0.0),
            sim.clock.state_template(),
            self.config.phase_params,
        )

    @property
    def episode_steps(self) -> int:
        """Policy steps after which an episode is truncated."""
        return self._episode_steps

    def initial_reference_time_s(self, sim: Simulation, rng: np.random.Generator) -> float:
        """Where an episode starts: a uniformly random reference time in the clip's reset
        window (one cycle of a loop; an open clip's moving part, ``Clip.reset_window_s``)."""
        start, end = sim.clip.reset_window_s
        return float(rng.uniform(start, end))

    def reset(self, sim: Simulation, heading_rad: float | None = None) -> None:
        """Start an episode (after the simulation's reset): the heading command is
        ``heading_rad``, or with a schedule the character's heading, or none."""
        if heading_rad is None and self.config.heading_commands is not None:
            heading_rad = heading_rad_of(sim.body.rotation)
        self.set_command(heading_rad)
        self._next_command_step = None
        self._phase_params = self.config.phase_params

    @property
    def phase_params(self) -> PhaseParams:
        """The phase adjustment in force (the configured one unless set since the reset)."""
        return self._phase_params

    def set_phase_params(self, params: Any) -> None:
        """Run the phase clock (eq. 5 or the signed stride rule, the contact-timing rules)
        with ``params`` (a ``PhaseParams`` or a dict of its fields) from the next step on:
        a controller's own clock during a transition. The next :meth:`reset` restores the
        configured one.

        Raises:
            TypeError, ValueError: a bad value (the field named).
        """
        self._phase_params = phase_params(params)

    @property
    def plays_configured_clock(self) -> bool:
        """Whether the phase clock in force is the configured one."""
        return self._phase_params == self.config.phase_params

    @property
    def heading_command_rad(self) -> float | None:
        """The commanded heading (rad about world z), or None: follow the reference's."""
        return self._heading_command_rad

    def set_command(self, heading_rad: float | None) -> None:
        """Command a heading (rad about world z) from the next step on; None: none.

        Raises:
            ValueError: a non-finite heading.
        """
        if heading_rad is not None:
            heading_rad = float(heading_rad)
            if not math.isfinite(heading_rad):
                raise ValueError(f"heading command must be finite, got {heading_rad}")
        self._heading_command_rad = heading_rad

    def target_heading_rad(self, sim: Simulation) -> float:
        """yaw_hat of the observation and the reward: the command, else the reference's."""
        command = self._heading_command_rad
        return sim.reference.yaw_rad if command is None else command

    def before_step(self, action: np.ndarray, sim: Simulation, rng: np.random.Generator) -> Control:
        """The simulation's control for ``action``; starts a scheduled push if one is due.

        Raises:
            ValueError: a mis-shaped action or a NaN/inf entry (named).
        """
        act = scale_action(action, self.config.action_scale)
        pushes, headings = self.config.pushes, self.config.heading_commands
        policy_hz = sim.config.policy_hz
        if pushes is not None and pushes.starts_at_step(sim.steps, policy_hz):
            sim.push(pushes.force_vector_n(rng), pushes.duration_s, pushes.point_body_m)
        if headings is not None:
            self._command_if_due(headings, sim, rng)
        now, body = sim.reference, sim.body
        position = body.position_m
        rate = self._phase_rate(
            phase_inputs(
                body,
                now,
                sim.next_touchdowns_s(),
                sim.ground_height_m(position[0], position[1]),
                sim.policy_dt_s,
                sim.clock.mean_speed_mps,
                sim.config.gravity_mps2,
            ),
            now,
            self._phase_params,
        )
        offset = velocity_offset_world(
            heading_rad_of(body.rotation), act.linear_velocity_mps, act.angular_velocity_radps
        )
        command = self._heading_command_rad
        return Control(act.landing_xy_m, offset, rate, math.nan if command is None else command)

    def _command_if_due(
        self, headings: HeadingSchedule, sim: Simulation, rng: np.random.Generator
    ) -> None:
        """A new random command when the schedule has one due at this step."""
        hz = sim.config.policy_hz
        if self._next_command_step is None:
            self._next_command_step = headings.next_step(0, hz, rng)
        if sim.steps >= self._next_command_step:
            yaw = heading_rad_of(sim.body.rotation)
            self.set_command(headings.draw(yaw, self._heading_command_rad, rng))
            self._next_command_step = headings.next_step(sim.steps, hz, rng)

    def after_step(self, sim: Simulation) -> TaskOutputs:
        """Observation, reward and termination at the simulation's current state.

        Raises:
            FloatingPointError: a non-finite observation (the simulation diverged).
        """
        now = sim.reference
        obs, terms = self._outputs(
            sim.body,
            sim.feet.record,
            now,
            sim.tracking_com_pos_m,
            self.target_heading_rad(sim),
            self._offsets_m,
            sim.terrain.surface,
            self.config.reward_weights,
        )
        if not np.isfinite(obs).all():
            raise FloatingPointError(
                f"non-finite observation {obs} (SRB state {sim.body}); the simulation diverged"
            )
        reason = termination_reason(
            sim.com_height_m(), float(now.com_pos_m[2]), float(sim.body.rotation[2, 2])
        )
        return TaskOutputs(obs, terms, reason)
