"""``SRBTrackEnv``: a single rigid body tracking a reference motion (Kwon et al. 2023).

The env holds the state (SRB, feet, reference time) and reads like the task; the maths
lives in :mod:`srb_env.task` (phase, feet, action, observation, reward, termination) and
:mod:`srb_env.sim` (PD law, contact QP, integrator). See docs/environment.md.

One policy step (``sim_hz / policy_hz`` simulation steps, 2 by default):

1. the action is validated, clipped and scaled (:func:`srb_env.task.action.scale_action`);
2. the phase rate is set once for the step (eq. 5 and the contact-timing rule);
3. every simulation step: the reference is sampled at the reference time tau; its contact
   schedule sets each foot's stance; swing feet filter towards their landing targets
   (eq. 1-4); the stance feet's toe/heel points on the terrain go to the contact QP with
   the PD acceleration towards the reference (target velocity = reference velocity plus
   the action's offsets); the body is integrated; tau advances by ``rate * dt``;
4. observation, reward and termination are computed at the new state.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from srb_env.envs.rendering import FrameData, SrbRenderer
from srb_env.motion import load_motion
from srb_env.reference import load_reference
from srb_env.sim.contact_qp import ContactQpSettings, ContactSolution
from srb_env.sim.lqr_filter import DEFAULT_ALPHA
from srb_env.sim.rigid_body import STANDARD_GRAVITY, RigidBodyParams, RigidBodyState
from srb_env.sim.srb_sim import DEFAULT_ACC_LIMIT, DEFAULT_KD, DEFAULT_KP, SrbSimulator
from srb_env.task.action import ACTION_DIM, ScaledAction, scale_action, velocity_offset_world
from srb_env.task.feet import FootState, contact_points
from srb_env.task.observation import OBS_DIM, heading_of
from srb_env.task.phase import PhaseParams, phase_rate
from srb_env.task.push import PushSchedule, push_steps
from srb_env.task.reference_track import ReferenceState, ReferenceTrack
from srb_env.task.reward import RewardTerms, RewardWeights
from srb_env.task.step_kernels import step_outputs, substep_inputs, tracking_target
from srb_env.task.termination import termination_reason
from srb_env.terrain import Terrain, make_terrain, surface_point

#: Values of the ``reference_anchor`` keyword.
REFERENCE_ANCHORS = ("world", "body")
#: Supplement: "episodes were set to terminate when they exceeded 3 seconds".
DEFAULT_EPISODE_S = 3.0


def _terrain_from(terrain: str | dict[str, Any]) -> Terrain:
    """A terrain from a kind name or a ``{"kind": ..., **params}`` dict (``Terrain.config()``)."""
    if isinstance(terrain, str):
        return make_terrain(terrain)
    if isinstance(terrain, dict):
        params = dict(terrain)
        if "kind" not in params:
            raise ValueError(f"terrain dict needs a 'kind' entry, got keys {sorted(params)}")
        return make_terrain(params.pop("kind"), **params)
    raise TypeError(
        f"terrain must be a kind name or a dict with 'kind', got {type(terrain).__name__}"
    )


class SRBTrackEnv(gym.Env):
    """Gymnasium env: PPO-style tracking of a reference SRB motion.

    Args:
        motion: DeepMimic clip name ("walk", "run", "jump", ...) or a motion file
            (DeepMimic ``.txt``/``.json`` or ``.bvh``).
        terrain: terrain kind ("flat", "heightfield", "slope", "stairs") or a dict
            ``{"kind": ..., **params}`` as ``Terrain.config()`` returns.
        friction_mu: friction coefficient of the contact pyramids, > 0.
        gravity_mps2: magnitude of gravity along -z (m/s^2), >= 0.
        policy_hz: policy (env step) rate (Hz), > 0.
        sim_hz: QP simulation rate (Hz), an integer multiple of ``policy_hz``.
        kp: PD stiffness towards the reference pose (1/s^2).
        kd: PD damping towards the target velocity (1/s).
        episode_s: episode length (s); reaching it truncates the episode.
        alpha: LQR filter strength of the swing feet (supplement: 8).
        phase_params: phase adjustment parameters (eq. 5, contact timing).
        reward_weights: reward term weights.
        pushes: a push schedule (``PushSchedule`` or a dict of its fields, e.g.
            ``{"force_n": 200, "duration_s": 0.2, "interval_s": 2, "direction": "random"}``),
            or None for no scheduled pushes; ``push`` pushes by hand either way.
        render_mode: None, or "rgb_array" for ``render()`` to return RGB frames
            (see :mod:`srb_env.envs.rendering`).
        reference_anchor: where the PD law and the reward's COM term put the reference
            COM: "world" (default: where the clip puts it, the SRB is pulled back to the
            clip's path) or "body" (horizontally at the SRB's own COM, so only height,
            orientation and velocities are tracked and a drift from the path costs
            nothing; an experiment, see docs/training.md).

    Raises:
        ValueError: a bad keyword; the message names it and lists the valid choices.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        motion: str | Path = "walk",
        terrain: str | dict[str, Any] = "flat",
        friction_mu: float = 1.0,
        gravity_mps2: float = STANDARD_GRAVITY,
        policy_hz: float = 60.0,
        sim_hz: float = 120.0,
        kp: float = DEFAULT_KP,
        kd: float = DEFAULT_KD,
        episode_s: float = DEFAULT_EPISODE_S,
        alpha: float = DEFAULT_ALPHA,
        phase_params: PhaseParams | None = None,
        reward_weights: RewardWeights | None = None,
        pushes: dict[str, Any] | PushSchedule | None = None,
        render_mode: str | None = None,
        reference_anchor: str = "world",
    ):
        if reference_anchor not in REFERENCE_ANCHORS:
            raise ValueError(
                f"reference_anchor {reference_anchor!r}: choose one of {REFERENCE_ANCHORS}"
            )
        valid_modes = [None, *self.metadata["render_modes"]]
        if render_mode not in valid_modes:
            raise ValueError(f"render_mode {render_mode!r} not supported; valid: {valid_modes}")
        for name, value in (("policy_hz", policy_hz), ("sim_hz", sim_hz)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        substeps = sim_hz / policy_hz
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(
                f"sim_hz ({sim_hz}) must be an integer multiple of policy_hz ({policy_hz})"
            )
        for name, value in (("kp", kp), ("kd", kd)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (math.isfinite(episode_s) and episode_s > 0):
            raise ValueError(f"episode_s must be finite and > 0, got {episode_s}")

        self.reference_anchor = reference_anchor
        self.motion = load_motion(motion)
        self.ref = load_reference(self.motion)
        self.terrain = _terrain_from(terrain)
        self.friction_mu = float(friction_mu)
        self.policy_hz = float(policy_hz)
        self.sim_hz = float(sim_hz)
        self.substeps = round(substeps)
        self.dt_sim_s = 1.0 / self.sim_hz
        self.kp, self.kd = float(kp), float(kd)
        self.episode_steps = max(1, round(episode_s * self.policy_hz))
        self.phase_params = phase_params or PhaseParams()
        self.reward_weights = reward_weights or RewardWeights()
        if isinstance(pushes, dict):
            pushes = PushSchedule.from_config(pushes)
        elif pushes is not None and not isinstance(pushes, PushSchedule):
            raise TypeError(
                f"pushes must be None, a dict or a PushSchedule, got {type(pushes).__name__}"
            )
        self.pushes = pushes
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.policy_hz}
        self._renderer: SrbRenderer | None = None

        inertia = self.ref.mean_inertia_body_kgm2
        self.body = RigidBodyParams(self.ref.mass_kg, 0.5 * (inertia + inertia.T), gravity_mps2)
        n_points = self.ref.contact_offsets_m.shape[0] * self.ref.contact_offsets_m.shape[1]
        self.qp_settings = ContactQpSettings(friction_mu=self.friction_mu, max_contacts=n_points)
        self.sim = SrbSimulator(self.body, RigidBodyState(), self.qp_settings)
        self.feet = FootState(alpha)
        self.track = ReferenceTrack(self.ref)
        self._n_points = n_points
        # What substep_inputs reads besides the state, fixed for the env's lifetime.
        self._substep_constants = (
            *self.track.arrays,
            self.ref.contact_offsets_m,
            *self.terrain.surface,
            self.reference_anchor == "body",
            self.kp,
            self.kd,
            DEFAULT_ACC_LIMIT,
            *self.feet.filter_arrays(self.dt_sim_s),
        )

        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)

        self._tau_s = 0.0
        self._steps = 0
        self._rate = 1.0
        self._now: ReferenceState | None = None
        self._push_force_n = np.zeros(3)
        self._push_point_body_m = np.zeros(3)
        self._push_steps_left = 0
        self._last_push: tuple[np.ndarray | None, np.ndarray | None] = (None, None)
        self._last_contacts = (np.zeros((n_points, 3)), np.zeros((n_points, 3)))

    # ------------------------------------------------------------------ helpers

    def _tracking_target(self, now: ReferenceState) -> np.ndarray:
        """(3,) COM position the PD law and the reward track (see ``reference_anchor``)."""
        return tracking_target(
            now.com_pos_m,
            self.sim.state.position_m,
            self.reference_anchor == "body",
            *self.terrain.surface,
        )

    def _ground_m(self, xy: np.ndarray) -> float:
        """Terrain height (m) under one world (x, y)."""
        return surface_point(*self.terrain.surface, float(xy[0]), float(xy[1]))[0]

    def _ref_com_on_terrain(self, now: ReferenceState) -> np.ndarray:
        """(3,) reference COM lifted by the terrain height under it (world frame, m)."""
        return tracking_target(now.com_pos_m, now.com_pos_m, False, *self.terrain.surface)

    def _height_m(self) -> float:
        """y: the SRB's COM height above the terrain under it (m)."""
        position = self.sim.state.position_m
        return float(position[2]) - self._ground_m(position[:2])

    def _phase_rate(self, now: ReferenceState) -> float:
        """dpsi/dt over the reference's for the coming policy step (section 2)."""
        return phase_rate(
            self.sim.state.linear_velocity_mps,
            now.com_vel_mps,
            self.track.mean_speed_mps,
            self._height_m() - float(now.com_pos_m[2]),
            self._tau_s,
            1.0 / self.policy_hz,
            self.track.next_touchdowns_s(self._tau_s),
            now.contact,
            *self.phase_params.values,
        )

    def _sim_step(
        self, act: ScaledAction, velocity_offset: np.ndarray
    ) -> tuple[ContactSolution, np.ndarray, np.ndarray]:
        """One QP step at the reference time tau; returns the solution, points and flags."""
        state = self.sim.state
        points, normals = np.empty((self._n_points, 3)), np.empty((self._n_points, 3))
        active = np.empty(self._n_points, dtype=bool)
        qdd_des = substep_inputs(  # reference, eq. 1-4, contact points, PD law
            self._tau_s,
            self.track.next_touchdowns_s(self._tau_s),
            *self._substep_constants,
            state.position_m,
            state.rotation,
            state.linear_velocity_mps,
            state.angular_velocity_radps,
            act.landing_xy_m,
            velocity_offset,
            self.feet.particles,
            self.feet.stance,
            points,
            normals,
            active,
        )
        push_force = push_point = None
        if self._push_steps_left > 0:
            self._push_steps_left -= 1
            push_force = self._push_force_n
            push_point = state.position_m + state.rotation @ self._push_point_body_m
        self._last_push = (push_force, push_point)
        result = self.sim.step(
            qdd_des, points, active, normals, self.dt_sim_s, push_force, push_point
        )
        return result, points, active

    def _observe(self, now: ReferenceState) -> tuple[np.ndarray, RewardTerms]:
        """The observation and the tracking reward against the reference state ``now``."""
        state = self.sim.state
        obs, terms = step_outputs(
            state.position_m,
            state.rotation,
            state.linear_velocity_mps,
            state.angular_velocity_radps,
            self.feet.particles,
            self.ref.contact_offsets_m,
            now.com_pos_m,
            now.rot,
            now.com_vel_mps,
            now.ang_vel_radps,
            now.foot_pos_m,
            now.foot_yaw_rad,
            now.contact,
            now.phase_rad,
            *self.terrain.surface,
            self.reference_anchor == "body",
            self.reward_weights.array,
        )
        if not np.isfinite(obs).all():
            raise FloatingPointError(
                f"non-finite observation {obs} (SRB state {self.sim.state}); "
                "the simulation diverged"
            )
        return obs, RewardTerms(*terms)

    def _info(self, now: ReferenceState) -> dict[str, Any]:
        return {
            "phase_rad": now.phase_rad,
            "reference_time_s": self._tau_s,
            "phase_rate_scale": self._rate,
            "reference_com_pos_m": self._ref_com_on_terrain(now).copy(),
            "foot_contact": self.feet.stance.copy(),
        }

    @property
    def reference_state(self) -> ReferenceState:
        """The reference at the current reference time (what the last observation and
        reward were computed against)."""
        if self._now is None:
            raise RuntimeError("call reset() first")
        return self._now

    # ---------------------------------------------------------------- pushes

    def push(
        self,
        force_n: np.ndarray,
        duration_s: float,
        point_body_m: np.ndarray = (0.0, 0.0, 0.0),
    ) -> None:
        """Push the body from the next simulation step on (replaces a running push).

        Args:
            force_n: (3,) force, world frame (N), held constant.
            duration_s: duration (s), > 0; rounded to whole simulation steps (at least 1).
            point_body_m: (3,) point of application in the body frame, relative to the
                COM (m); the origin applies no torque.

        Raises:
            ValueError: non-finite or mis-shaped inputs.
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
        self._push_steps_left = push_steps(duration_s, self.sim_hz)

    # ---------------------------------------------------------------- gym API

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start on the reference state at a uniformly random phase (seeded by ``seed``).

        ``options={"reference_time_s": tau}`` starts at reference time tau instead (the
        random draw is still made, so the generator's stream does not depend on it).
        """
        super().reset(seed=seed)
        self._tau_s = float(self.np_random.uniform(0.0, self.ref.duration_s))
        options = options or {}
        unknown = sorted(set(options) - {"reference_time_s"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid: ['reference_time_s']")
        if "reference_time_s" in options:
            tau = float(options["reference_time_s"])
            if not math.isfinite(tau):
                raise ValueError(f"reference_time_s must be finite, got {tau}")
            self._tau_s = tau
        self._steps = 0
        self._rate = 1.0
        self._push_steps_left = 0
        now = self.track.at(self._tau_s)
        # The QP's solvers restart cold (zero warm start, OSQP's initial rho), so a
        # seeded reset does not depend on history (tested) and keeps its OSQP set-ups.
        self.sim.reset(
            RigidBodyState(
                self._ref_com_on_terrain(now), now.rot, now.com_vel_mps, now.ang_vel_radps
            )
        )
        self.feet.reset(now.foot_pos_m[:, :2], now.foot_yaw_rad, now.contact)
        self._now = now
        self._last_push = (None, None)
        points, _ = contact_points(
            self.feet.xy_m, self.feet.yaw_rad, self.ref.contact_offsets_m, self.terrain
        )
        self._last_contacts = (points, np.zeros_like(points))
        return self._observe(now)[0], self._info(now)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Advance one policy step; see the module docstring.

        Raises:
            ValueError: NaN or infinite action entries (named), or a wrong shape.
        """
        if self._now is None:
            raise RuntimeError("call reset() before step()")
        act = scale_action(action)
        if self.pushes is not None and self.pushes.starts_at_step(self._steps, self.policy_hz):
            self.push(
                self.pushes.force_vector_n(self.np_random),
                self.pushes.duration_s,
                self.pushes.point_body_m,
            )
        now = self._now
        self._rate = self._phase_rate(now)
        velocity_offset = velocity_offset_world(
            heading_of(self.sim.state.rotation), act.linear_velocity_mps, act.angular_velocity_radps
        )
        fallback, iterations = False, 0
        for _ in range(self.substeps):
            result, points, active = self._sim_step(act, velocity_offset)
            fallback |= result.fallback
            iterations += result.iterations
            self._tau_s += self._rate * self.dt_sim_s
        self._steps += 1

        now = self._now = self.track.at(self._tau_s)
        obs, terms = self._observe(now)
        reason = termination_reason(
            self._height_m(), float(now.com_pos_m[2]), float(self.sim.state.rotation[2, 2])
        )
        terminated = reason is not None
        truncated = not terminated and self._steps >= self.episode_steps
        info = self._info(now)
        push_force, push_point = self._last_push
        self._last_contacts = (points, result.forces_n)
        info.update(
            contact_forces_n=result.forces_n.copy(),
            contact_points_m=points,
            contact_active=active,
            qp_status=result.status,
            qp_outcome=result.outcome.value,
            qp_iterations=iterations,
            qp_fallback=fallback,
            reward_terms=terms.as_dict(),
            push_force_n=np.zeros(3) if push_force is None else push_force.copy(),
            push_point_m=(self.sim.state.position_m.copy() if push_point is None else push_point),
            termination_reason=reason,
        )
        return obs, terms.reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """The current frame as a (H, W, 3) uint8 RGB array (``render_mode="rgb_array"``).

        Returns None, with a warning, when the env was made without a render mode.
        """
        if self.render_mode is None:
            gym.logger.warn('render() needs render_mode="rgb_array" at construction')
            return None
        if self._now is None:
            raise RuntimeError("call reset() before render()")
        if self._renderer is None:
            self._renderer = SrbRenderer(
                self.terrain, self.body.mass_kg, self.body.inertia_body_kgm2, self.body.gravity_mps2
            )
        state, now = self.sim.state, self._now
        points, forces = self._last_contacts
        push_force, push_point = self._last_push
        return self._renderer.render(
            FrameData(
                com_pos_m=state.position_m,
                rotation=state.rotation,
                ref_com_pos_m=self._ref_com_on_terrain(now),
                ref_rotation=now.rot,
                foot_points_m=points.reshape(len(self.feet.stance), -1, 3),
                foot_stance=self.feet.stance,
                forces_n=forces,
                push_force_n=np.zeros(3) if push_force is None else push_force,
                push_point_m=state.position_m if push_point is None else push_point,
                time_s=self._steps / self.policy_hz,
                phase_rad=now.phase_rad,
            )
        )

    def close(self) -> None:
        """Release the renderer's figure."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
