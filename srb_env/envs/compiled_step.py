"""A whole env step as one compiled call, for batched training on the box-QP path.

``SRBTrackEnv.step`` is, on ``qp_solver="box"``, one compiled call for the simulation
(:mod:`srb_env.sim.policy_step`) wrapped in Python for the rest: the task's control, the
re-anchoring of the reference, the observation, reward and termination, and the info.
:func:`env_step` composes all of it into one call from the same kernels:

1. the control (``TrackingTask.before_step``): the action clipped and scaled
   (:func:`srb_env.task.action.clip_and_scale`), the phase rate of eq. 5 and the contact
   timing (:func:`srb_env.task.phase.phase_inputs`, :func:`~srb_env.task.phase.phase_rate`),
   the velocity offsets in world axes (:func:`srb_env.task.action.velocity_offset_world`);
2. the simulation's QP steps (:func:`srb_env.sim.policy_step.policy_step`);
3. the reference at the new tau and the tracking target
   (:func:`srb_env.sim.reference_clock.anchored_reference`,
   :func:`srb_env.sim.substep.tracking_target`), as ``Simulation`` re-reads them;
4. the observation and the reward (:func:`srb_env.task.outputs.step_outputs`), written
   straight into the caller's observation row, and the termination rule
   (:func:`srb_env.task.termination.termination_code`).

What stays in Python is what is rare: a scheduled push is started (and its direction
drawn from the env's generator) before the call when one is due; the full info is built
from the state only when asked for (:meth:`CompiledEnvStep.info`), which training does at
an episode's end. The trajectory is the one of ``SRBTrackEnv.step`` bit for bit (tested,
flat and height field, with pushes, over terminations and resets).

Supported: ``qp_solver="box"``, the "world" and "body" reference anchors, any terrain,
push schedules, a heading command set by ``set_command``. Not supported (``SRBTrackEnv.
step_into`` then takes the Python step, :func:`unsupported_reason` says why): the OSQP
solver, the "root" anchor, boxes (``obstacles``), heading schedules (``heading_commands``),
another clip played (``play_reference``), other gains (``set_gains``), another
capture term (``set_capture_gain``), path pull (``set_path_pull``) or contact limits
(``set_contact_limits``).

The kernel compiles where it is first bound (the box path's first ``step_into``), never
on the default OSQP path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import specialise
from srb_env.reference.schedule import next_touchdowns
from srb_env.sim.box_stance_solver import BAD_INPUT
from srb_env.sim.policy_step import PolicyStepBuffers, PolicyStepConstants, PushInput, policy_step
from srb_env.sim.reference_clock import NO_ANCHOR, Anchor, anchored_reference
from srb_env.sim.rigid_body import StateRecord
from srb_env.sim.simulation import CompiledAdvance, StepResult
from srb_env.sim.substep import Control, tracking_target
from srb_env.spatial import heading_rad
from srb_env.task.action import ACTION_DIM, clip_and_scale, velocity_offset_world
from srb_env.task.observation import OBS_DIM
from srb_env.task.outputs import step_outputs
from srb_env.task.phase import PhaseParams, phase_inputs, phase_rate
from srb_env.task.reward import RewardWeights
from srb_env.task.termination import termination_code
from srb_env.terrain import surface_point

if TYPE_CHECKING:
    from srb_env.envs.srb_track import SRBTrackEnv

#: :func:`env_step`'s status codes: the step ran; it stopped before changing anything on
#: a non-finite action, or on a phase rate that is not finite and > 0; the simulation
#: stopped on a non-finite QP input (``policy_step``'s ``BAD_INPUT``); the observation
#: is not finite (the state was advanced).
OK, BAD_ACTION, BAD_RATE, BAD_QP_INPUT, BAD_OBSERVATION = range(5)


class TaskConstants(NamedTuple):
    """What :func:`env_step` reads of the task, fixed between configurations.

    Attributes:
        phase_params: the phase adjustment.
        weights: the reward weights.
        window_s: one policy step (s).
        mean_speed_mps: v_bar of eq. 5 (m/s), the played clip's.
        action_scale: the action's multiplier after clipping.
        gravity_mps2: g (m/s^2), for the phase clock's ballistic flight rule.
    """

    phase_params: PhaseParams
    weights: RewardWeights
    window_s: float
    mean_speed_mps: float
    action_scale: float
    gravity_mps2: float


class EnvStepConstants(NamedTuple):
    """:func:`env_step`'s constants: the simulation's compiled step's and the task's."""

    policy: PolicyStepConstants
    task: TaskConstants


class EnvStepInput(NamedTuple):
    """One call's inputs besides the state.

    Attributes:
        action: (ACTION_DIM,) the raw action, float64.
        tau_s: the reference time tau at the start (s).
        anchor: where the reference is moved (``NO_ANCHOR`` for the supported anchors).
        heading_command_rad: the commanded heading (rad), NaN for none (the reference's).
        push: the push in progress.
    """

    action: np.ndarray
    tau_s: float
    anchor: Anchor
    heading_command_rad: float
    push: PushInput


class EnvStepOutput(NamedTuple):
    """What :func:`env_step` writes besides the state: the observation row and the
    tracking target."""

    observation: np.ndarray
    tracking_com_pos_m: np.ndarray


class EnvSlot(NamedTuple):
    """One env's records as a block of envs is stepped (:mod:`srb_env.envs.block_step`):
    :func:`env_step`'s arguments but the per-step scalars (tau, the heading command, the
    push's steps left, which the block keeps in an array).

    Attributes:
        constants, state, buffers: :func:`env_step`'s.
        anchor: ``NO_ANCHOR`` (the supported anchors).
        push_force_n, push_point_body_m: the push's (``PushInput``'s arrays).
        out: where the observation and the tracking target go.
    """

    constants: EnvStepConstants
    state: StateRecord
    buffers: PolicyStepBuffers
    anchor: Anchor
    push_force_n: np.ndarray
    push_point_body_m: np.ndarray
    out: EnvStepOutput


@njit(cache=True)
def env_step(
    constants: EnvStepConstants,
    state: StateRecord,
    buffers: PolicyStepBuffers,
    inputs: EnvStepInput,
    out: EnvStepOutput,
) -> tuple[int, float, int, int, int, int, int, bool, bool, float, float, int]:
    """One env step (module docstring): the state and ``buffers`` advanced in place, the
    observation (float32) and the tracking target written to ``out``.

    Returns:
        (status, tau_s, push_steps_left, outcome, box_status, iterations,
        total_iterations, fallback, pushed, phase_rate, reward, termination): a status
        code of this module, then what ``policy_step`` returns, the step's phase rate, the
        reward and the termination code (an index of ``TERMINATION_REASONS``).
    """
    policy, task = constants.policy, constants.task
    substep = policy.substep
    table, surface = substep.reference, substep.surface
    tau_s, anchor = inputs.tau_s, inputs.anchor
    scaled, finite = clip_and_scale(inputs.action, task.action_scale)
    if not finite:
        return BAD_ACTION, tau_s, 0, 0, -1, 0, 0, False, False, 0.0, 0.0, 0
    now = anchored_reference(tau_s, table, anchor)
    position = state.position_m
    rate = phase_rate(
        phase_inputs(
            state,
            now,
            next_touchdowns(tau_s, policy.touchdowns),
            surface_point(surface, position[0], position[1])[0],
            task.window_s,
            task.mean_speed_mps,
            task.gravity_mps2,
        ),
        now,
        task.phase_params,
    )
    if not (math.isfinite(rate) and rate > 0):
        return BAD_RATE, tau_s, 0, 0, -1, 0, 0, False, False, rate, 0.0, 0
    control = Control(
        scaled[:4].copy().reshape(2, 2),
        velocity_offset_world(heading_rad(state.rotation), scaled[4:7], scaled[7:10]),
        rate,
        inputs.heading_command_rad,
    )
    tau_s, steps_left, outcome, status, iterations, total, fallback, pushed = policy_step(
        policy, state, buffers, control, anchor, tau_s, inputs.push
    )
    code, reward, reason = BAD_QP_INPUT, 0.0, 0  # the QP refused its inputs: no outputs
    if outcome != BAD_INPUT:
        now = anchored_reference(tau_s, table, anchor)
        target = tracking_target(now.com_pos_m, state.position_m, substep.pull_radius_m, surface)
        heading = inputs.heading_command_rad
        if math.isnan(heading):
            heading = heading_rad(now.rot)
        obs, terms = step_outputs(
            state,
            buffers.feet,
            now,
            target,
            heading,
            substep.contact_offsets_m,
            surface,
            task.weights,
        )
        code = OK
        for i in range(obs.shape[0]):
            out.observation[i] = obs[i]
            if not math.isfinite(obs[i]):
                code = BAD_OBSERVATION
        for i in range(3):
            out.tracking_com_pos_m[i] = target[i]
        height_m = position[2] - surface_point(surface, position[0], position[1])[0]
        reward = terms.reward
        reason = termination_code(height_m, now.com_pos_m[2], state.rotation[2, 2])
    return (
        code,
        tau_s,
        steps_left,
        outcome,
        status,
        iterations,
        total,
        fallback,
        pushed,
        rate,
        reward,
        reason,
    )


def unsupported_reason(env: SRBTrackEnv) -> str | None:
    """Why ``env``'s configuration and state cannot take :func:`env_step`, or None."""
    sim, config = env.simulation, env.sim_config
    if config.qp_solver != "box":
        return f'qp_solver is {config.qp_solver!r} (the compiled step needs "box")'
    if config.reference_anchor == "root":
        return 'reference_anchor "root" re-anchors the reference in Python'
    if config.obstacles:
        return "boxes (obstacles) are stepped in Python"
    if env.task_config.heading_commands is not None:
        return "a heading schedule (heading_commands) draws its commands in Python"
    if not sim.plays_configured_controller:
        return (
            "another clip, other gains, capture term, take-off yaw rule, path pull or "
            "contact limits are played (play_reference / set_gains / set_capture_gain / "
            "set_takeoff_yaw_gain / set_path_pull / set_contact_limits)"
        )
    if not env.task.plays_configured_clock:
        return "another phase clock is set (set_phase_params)"
    return None


class CompiledEnvStep:
    """:func:`env_step` bound to one env (its simulation's records and its task).

    Args:
        env: an env whose :func:`unsupported_reason` is None; the binding follows its
            rebindings (a new configuration, task or compiled policy step).
    """

    def __init__(self, env: SRBTrackEnv):
        self._env = env
        self._bound_to: tuple[Any, Any, bool] | None = None
        self._kernel = None
        self._last: tuple[int, int, int, bool, int] | None = None
        self._push_key: tuple[Any, int] | None = None
        self._push_plan: frozenset[int] | None = None

    def supported(self) -> bool:
        """Whether the env can take the compiled step now (rebinding when it changed)."""
        env = self._env
        key = (env.simulation.policy_step, env.task, env.task.plays_configured_clock)
        if key != self._bound_to:
            self._bound_to = key
            self._kernel = None if unsupported_reason(env) else self._bind()
        return self._kernel is not None

    def _bind(self) -> Any:
        env = self._env
        sim, task = env.simulation, env.task
        policy = sim.policy_step
        self._constants = EnvStepConstants(
            policy.constants,
            TaskConstants(
                task.config.phase_params,
                task.config.reward_weights,
                sim.policy_dt_s,
                sim.clock.mean_speed_mps,
                task.config.action_scale,
                sim.config.gravity_mps2,
            ),
        )
        self._buffers = policy.buffers
        self._tracking = np.zeros(3)
        example = EnvStepInput(np.zeros(ACTION_DIM), 0.0, NO_ANCHOR, math.nan, sim.push_input())
        return specialise(
            env_step,
            self._constants,
            sim.body,
            self._buffers,
            example,
            EnvStepOutput(np.zeros(OBS_DIM, np.float32), self._tracking),
        )

    def step(self, action: np.ndarray, observation_out: np.ndarray) -> tuple[float, bool, bool]:
        """One step of the env (:meth:`supported` must be True): the observation written
        to ``observation_out`` ((OBS_DIM,) float32), (reward, terminated, truncated)
        returned; :meth:`info` builds the info.

        Raises:
            ValueError: a mis-shaped action, a NaN or infinite entry (named), a phase
                rate that is not finite and > 0, non-finite QP inputs (named).
            FloatingPointError: a non-finite observation (the simulation diverged).
        """
        env = self._env
        sim = env.simulation
        action = np.ascontiguousarray(action, dtype=float)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        out = observation_out
        if out.dtype != np.float32 or out.shape != (OBS_DIM,) or not out.flags.c_contiguous:
            raise ValueError(
                f"observation_out must be a contiguous ({OBS_DIM},) float32 array, got "
                f"{out.shape} {out.dtype}"
            )
        if self.push_due():
            self.start_push(action)
        push = sim.push_input()
        command = self.heading_command_rad()
        inputs = EnvStepInput(action, sim.reference_time_s, NO_ANCHOR, command, push)
        tracking = np.empty(3)
        done = self._kernel(
            self._constants,
            sim.body,
            self._buffers,
            inputs,
            EnvStepOutput(observation_out, tracking),
        )
        self.raise_refused(done[0], action, done[9])
        return self.finish(done, tracking, sim.steps + 1)

    def _push_steps(self) -> frozenset[int] | None:
        """The steps within the episode at which the task's push schedule starts a push,
        or None without a schedule. Computed again whenever the schedule changes: a
        randomised env draws a new one at every reset without a new task."""
        task = self._env.task
        pushes, steps = task.config.pushes, task.episode_steps
        if self._push_key is None or self._push_key[0] is not pushes or self._push_key[1] != steps:
            hz = self._env.simulation.config.policy_hz
            self._push_key = (pushes, steps)
            self._push_plan = (
                None
                if pushes is None
                else frozenset(k for k in range(steps) if pushes.starts_at_step(k, hz))
            )
        return self._push_plan

    def push_due(self) -> bool:
        """Whether a scheduled push may start at this step (:meth:`start_push` decides)."""
        plan = self._push_steps()
        if plan is None:
            return False
        steps = self._env.simulation.steps
        return steps in plan or steps >= self._env.task.episode_steps  # (past the limit: asked)

    def next_push_step(self, from_step: int | None = None) -> float:
        """The first step from ``from_step`` (None: now) on at which :meth:`push_due`
        holds (inf: none)."""
        plan = self._push_steps()
        if plan is None:
            return math.inf
        steps = self._env.simulation.steps if from_step is None else from_step
        limit = self._env.task.episode_steps
        return min((k for k in plan if k >= steps), default=max(steps, limit))

    def heading_command_rad(self) -> float:
        """The task's heading command as :func:`env_step` takes it (NaN for none)."""
        command = self._env.task.heading_command_rad
        return math.nan if command is None else command

    def raise_refused(self, code: int, action: np.ndarray, rate: float) -> None:
        """The error of a step :func:`env_step` refused before it changed anything (its
        status ``code`` and phase ``rate``), as the Python step raises it; nothing else."""
        if code in (BAD_ACTION, BAD_RATE):
            self._raise_before(action, rate)

    def finish(
        self, done: Sequence[Any], tracking_com_pos_m: np.ndarray, steps: int
    ) -> tuple[float, bool, bool]:
        """Take over :func:`env_step`'s result ``done`` (its tuple, or the same values as
        floats) of the last step taken, which changed the state (:meth:`raise_refused`
        passed): its errors raised as the Python step raises them, the simulation's state
        committed; (reward, terminated, truncated) returned.

        Args:
            done: what :func:`env_step` returned.
            tracking_com_pos_m: (3,) the tracking target it wrote (kept: a new array).
            steps: policy steps since the reset, that step included.
        """
        sim = self._env.simulation
        code, tau_s, steps_left, outcome, status, iterations, total, fallback, pushed = done[:9]
        if code == BAD_QP_INPUT:
            sim.policy_step.raise_bad_input(sim.body)
        advance = CompiledAdvance(
            steps, tau_s, int(steps_left), bool(pushed), done[9], tracking_com_pos_m
        )
        sim.commit_compiled_step(advance)
        self._last = (outcome, status, iterations, fallback, total)
        if code == BAD_OBSERVATION:
            self._env.task.after_step(sim)  # raises FloatingPointError, naming the state
        terminated = done[11] != 0
        truncated = not terminated and sim.steps >= self._env.task.episode_steps
        return done[10], terminated, truncated

    def slot(self, observation_row: np.ndarray, tracking_com_pos_m: np.ndarray) -> EnvSlot:
        """What :func:`srb_env.envs.block_step.block_step` reads and writes of this env
        (:meth:`supported` must be True; valid until the next reset, push or rebinding):
        the observation goes to ``observation_row`` ((OBS_DIM,) float32) and the tracking
        target to ``tracking_com_pos_m`` ((3,))."""
        push = self._env.simulation.push_input()
        return EnvSlot(
            self._constants,
            self._env.simulation.body,
            self._buffers,
            NO_ANCHOR,
            push.force_n,
            push.point_body_m,
            EnvStepOutput(observation_row, tracking_com_pos_m),
        )

    def start_push(self, action: np.ndarray) -> None:
        """A scheduled push due now, as ``TrackingTask.before_step`` starts it (the action
        checked first, so that a bad action raises before the generator is drawn)."""
        env = self._env
        task, sim = env.task, env.simulation
        pushes = task.config.pushes
        if not pushes.starts_at_step(sim.steps, sim.config.policy_hz):
            return
        if not np.isfinite(action).all():
            self._raise_before(action, 1.0)
        sim.push(pushes.force_vector_n(env.np_random), pushes.duration_s, pushes.point_body_m)

    @staticmethod
    def _raise_before(action: np.ndarray, rate: float) -> None:
        """The error of a step refused before it changed anything (as the Python step's)."""
        from srb_env.task.action import scale_action

        scale_action(action)  # raises on a non-finite entry, naming it
        raise ValueError(f"phase_rate must be finite and > 0, got {rate}")

    @property
    def qp_fallback(self) -> bool:
        """Whether any QP step of the last step fell back (the info's ``qp_fallback``)."""
        return bool(self._last[3])

    def step_result(self) -> StepResult:
        """The simulation's :class:`StepResult` of the last step (built now; valid until
        the next step)."""
        outcome, status, iterations, fallback, total = (int(v) for v in self._last)
        solution = self._env.simulation.policy_step.solution(outcome, status, iterations)
        return StepResult(solution, bool(fallback), total)
