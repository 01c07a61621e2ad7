"""The switchable contact-QP solver (``qp_solver``): the exact box solver and OSQP give
the same closed-loop motion, both keep the physics invariants, the box path is
deterministic, a bad value is refused by name; the box path's compiled policy step
(srb_env/sim/policy_step.py) gives the Python loop's trajectory."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

from srb_env.envs.srb_track import SRBTrackEnv
from srb_env.reference.schedule import next_touchdown_s, next_touchdowns, touchdown_table
from srb_env.sim.config import SimConfig
from srb_env.sim.contact_qp import ContactQp, QpOutcome
from srb_env.sim.rigid_body import RigidBodyState, bias_wrench, mass_matrix
from tests.conftest import CMU_BVH, seeded_rollout
from trainers.policy import Policy

_HF = "heightfield"
_PUSHES = {"force_n": 500.0, "interval_s": 0.3}
#: (shipped policy, env id, terrain, pushes): the three clips, flat and rough ground, pushes.
SCENARIOS = [
    ("walk", "SRBTrack-Walk-v0", {"kind": "flat"}, None),
    ("run", "SRBTrack-Run-v0", {"kind": _HF, "amplitude_m": 0.1}, None),
    ("jump", "SRBTrack-Jump-v0", {"kind": "flat"}, {"force_n": 400.0, "interval_s": 0.4}),
    ("walk_push", "SRBTrack-Walk-v0", {"kind": _HF, "amplitude_m": 0.2}, _PUSHES),
]
#: Policy steps compared: 1 s at 60 Hz.
STEPS = 60


def _make(policy: Policy, env_id: str, terrain: dict, pushes, solver: str) -> SRBTrackEnv:
    kwargs = {"terrain": terrain, "pushes": pushes, "qp_solver": solver}
    env_id, kwargs = policy.env_for(env_id, kwargs)
    return gym.make(env_id, **kwargs).unwrapped


def _states(env: SRBTrackEnv, policy: Policy, seed: int = 3) -> np.ndarray:
    """(steps, 18) COM position, rotation, velocities after each policy step."""
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(STEPS):
        obs, _, terminated, _, _ = env.step(policy(obs, env.action_space.shape[0]))
        snap = env.snapshot()
        out.append(
            np.concatenate([snap.com_pos_m, snap.rot.ravel(), snap.lin_vel_mps, snap.ang_vel_radps])
        )
        assert not terminated
    return np.array(out)


class _QpChecker:
    """Wraps a simulation's ``ContactQp.solve`` and checks every solution against numpy:
    Newton-Euler with the state it was given, forces in the cones, their sum and moment
    equal to the reported wrench, no force at inactive points."""

    def __init__(self, env: SRBTrackEnv):
        sim = env.simulation
        self.params, self.mu = sim.body_params, sim.config.friction_mu
        self.solved = self.calls = 0
        qp = sim.srb.qp
        solve = qp.solve

        def checked(state, qdd_des, points, active, normals, wrench=None):
            before = RigidBodyState(*(a.copy() for a in state.record))
            sol = solve(state, qdd_des, points, active, normals, wrench)
            self._check(before, sol, points, active, normals, wrench)
            return sol

        qp.solve = checked

    def _check(self, state, sol, points, active, normals, wrench) -> None:
        weight = self.params.mass_kg * self.params.gravity_mps2
        self.calls += 1
        self.solved += sol.outcome in (QpOutcome.SOLVED, QpOutcome.NO_CONTACT)
        external = np.zeros(6) if wrench is None else wrench
        np.testing.assert_allclose(
            mass_matrix(self.params, state.rotation) @ sol.acceleration
            + bias_wrench(self.params, state),
            sol.contact_wrench + external,
            atol=1e-8 * weight,
        )
        forces = sol.forces_n
        np.testing.assert_array_equal(forces[~active], 0.0)
        f_n = np.sum(forces * normals, axis=1)
        f_t = np.linalg.norm(forces - f_n[:, None] * normals, axis=1)
        assert np.all(f_t <= self.mu * f_n + 1e-9 * weight)
        np.testing.assert_allclose(forces.sum(0), sol.contact_wrench[:3], atol=1e-9 * weight)
        moment = np.cross(points - state.position_m, forces).sum(0)
        np.testing.assert_allclose(moment, sol.contact_wrench[3:], atol=1e-8 * weight)


@pytest.mark.parametrize(("name", "env_id", "terrain", "pushes"), SCENARIOS)
def test_box_and_osqp_closed_loops_stay_close_and_keep_the_invariants(
    name, env_id, terrain, pushes
):
    policy = Policy.load(name)
    runs = {}
    for solver in ("osqp", "box"):
        env = _make(policy, env_id, terrain, pushes, solver)
        # The box path's QP steps through ContactQp.solve, where the checker sees them
        # (the compiled policy step gives the same trajectory: tested below).
        checker = _QpChecker(_python_loop(env))
        runs[solver] = _states(env, policy)
        assert checker.calls == 2 * STEPS
        assert checker.solved == checker.calls
    diff = np.abs(runs["box"] - runs["osqp"]).max(axis=0)
    # The bound: 5 mm, 5e-3 in the rotation matrix (0.3 deg), 0.05 m/s, 0.1 rad/s after
    # 1 s. Measured (seeds 3 and 4): at most 8.5e-4 m, 5e-4, 4.2e-3 m/s, 7.9e-3 rad/s (the
    # run on the height field; the others 2e-5 m or less). OSQP's answers differ from the
    # exact ones by ~1e-5 m g on most steps, up to 2e-2 m g on rare ones
    # (docs/box-qp.md); the policy's closed loop carries such differences forward.
    assert diff[:3].max() < 5e-3, diff
    assert diff[3:12].max() < 5e-3, diff
    assert diff[12:15].max() < 5e-2, diff
    assert diff[15:].max() < 1e-1, diff


def test_box_path_same_seed_same_trajectory():
    pushes = {"force_n": 300.0, "interval_s": 0.3}
    a = seeded_rollout(SRBTrackEnv(motion="walk", qp_solver="box", pushes=pushes), 7, 60)
    env = SRBTrackEnv(motion="walk", qp_solver="box", pushes=pushes)
    seeded_rollout(env, 3, 30)  # history (warm starts, stance cache) must not leak through a reset
    for x, y in zip(a, seeded_rollout(env, 7, 60), strict=True):
        np.testing.assert_array_equal(x, y)


def test_qp_solver_setting_is_validated_and_switches_between_episodes():
    with pytest.raises(ValueError, match=r"qp_solver 'cvx': choose one of \('osqp', 'box'\)"):
        SimConfig(qp_solver="cvx")
    with pytest.raises(ValueError, match="qp_solver"):
        SRBTrackEnv(motion="walk", qp_solver="cvx")
    env = SRBTrackEnv(motion="walk")
    assert env.qp_solver == "osqp"
    assert env.config()["qp_solver"] == "osqp"
    env.reset(seed=0, options={"qp_solver": "box"})
    assert env.qp_solver == "box"
    assert env.simulation.srb.qp.settings.solver == "box"
    assert env.step(np.zeros(10))[4]["qp_status"] in ("converged", "no_contact")
    with pytest.raises(AttributeError, match="reset"):
        env.qp_solver = "osqp"


def _trace(env: SRBTrackEnv, actions, seed: int = 5) -> np.ndarray:
    """Per policy step: observation, reward, the snapshot's state, feet, contact forces,
    push, tau, and the step's QP report."""
    obs, _ = env.reset(seed=seed)
    rows = []
    for action in actions(obs):
        obs, reward, terminated, truncated, info = env.step(action)
        snap = env.snapshot()
        fields = [
            obs,
            [reward, snap.reference_time_s, info["qp_iterations"], info["qp_fallback"]],
            snap.com_pos_m,
            snap.rot.ravel(),
            snap.lin_vel_mps,
            snap.ang_vel_radps,
            snap.foot_pos_m.ravel(),
            snap.foot_vel_mps.ravel(),
            snap.contact_points_m.ravel(),
            snap.contact_force_n.ravel(),
            snap.push_force_n,
            snap.push_point_m,
            snap.tracking_com_pos_m,
        ]
        rows.append(np.concatenate([np.ravel(f) for f in fields]))
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + len(rows))
    return np.array(rows)


def _python_loop(env: SRBTrackEnv) -> SRBTrackEnv:
    """The same env stepping its QP steps in Python through ContactQp(solver="box")."""
    env.simulation._policy_step = None
    env.simulation._policy_step_unbound = False  # and not bound again at the next step
    return env


@pytest.mark.parametrize(("name", "env_id", "terrain", "pushes"), SCENARIOS)
def test_compiled_policy_step_gives_the_python_loop_trajectory(name, env_id, terrain, pushes):
    policy = Policy.load(name)

    def actions(obs0):
        rng = np.random.default_rng(0)
        for k in range(90):  # the policy's actions, then random ones (falls, flights)
            yield policy(obs0, 10) if k < 45 else rng.uniform(-1, 1, 10)

    compiled = _make(policy, env_id, terrain, pushes, "box")
    assert compiled.simulation.policy_step is not None
    a = _trace(compiled, actions)
    b = _trace(_python_loop(_make(policy, env_id, terrain, pushes, "box")), actions)
    # Equal to round-off (measured: bit-identical here; the two paths sum a push point
    # p + R r in a different order).
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    assert a[:, -21:-15].any() or pushes is None  # the pushes acted


def test_compiled_policy_step_projected_fallbacks_match_the_python_loop():
    runs = []
    for compiled in (True, False):
        env = SRBTrackEnv(motion="jump", qp_solver="box")
        sim = env.simulation
        settings = dataclasses.replace(sim.srb.qp.settings, box_max_iter=3)
        sim.srb.qp = ContactQp(sim.body_params, settings)
        sim._bind_kernels()
        if not compiled:
            _python_loop(env)
        actions = np.random.default_rng(1).uniform(-1, 1, (60, 10))
        runs.append(_trace(env, lambda _, actions=actions: iter(actions)))
    fallbacks = runs[0][:, env.observation_space.shape[0] + 3]
    assert 0 < fallbacks.sum() < len(fallbacks)  # some steps fell back, some solved
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-9)


def test_compiled_policy_step_names_a_non_finite_input():
    for compiled in (True, False):
        env = SRBTrackEnv(motion="walk", qp_solver="box")
        if not compiled:
            _python_loop(env)
        env.reset(seed=0)
        env.simulation.body.angular_velocity_radps[1] = np.nan  # the live state, by hand
        with pytest.raises(ValueError, match="qdd_des must be finite"):
            env.step(np.zeros(10))


@pytest.mark.parametrize("motion", ["walk", "run", "jump", str(CMU_BVH)])
def test_compiled_next_touchdowns_are_the_reference_clocks(motion):
    sim = SRBTrackEnv(motion=motion).simulation
    table = touchdown_table(sim.ref)
    period = sim.clock.period_s
    taus = np.concatenate(
        [np.linspace(-1.5 * period, 3.5 * period, 997), np.asarray(sim.clock.touchdowns_s[0])]
    )
    for tau in taus:
        expected = [
            next_touchdown_s(td, float(tau), period, sim.ref.loop) for td in sim.clock.touchdowns_s
        ]
        np.testing.assert_array_equal(next_touchdowns(float(tau), table), expected)
