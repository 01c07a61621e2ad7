"""Compiled QP kernels against dense numpy formulas; records and their misuse."""

import dataclasses

import numpy as np
import pytest
from numba.core.errors import TypingError

from srb_env.sim.contact_qp import COST_SCALE, ContactQpSettings
from srb_env.sim.contact_qp_kernels import (
    READY,
    ContactProblem,
    CostScaling,
    StanceData,
    contact_outputs,
    prepare_qp,
)
from srb_env.sim.friction_geometry import friction_pyramid, stance_maps
from srb_env.sim.osqp_stance_solver import AdmmSchedule, OsqpStanceSolver
from srb_env.sim.rigid_body import (
    RigidBodyParams,
    RigidBodyState,
    bias_wrench,
    integrate,
    mass_matrix,
)
from srb_env.spatial import so3_exp
from tests.qp_oracles import contact_wrench_map

BODY = RigidBodyParams(45.0, np.diag([3.1, 2.6, 0.7]))
FEET = np.array([[0.12, 0.1, 0.0], [-0.12, 0.1, 0.0], [0.12, -0.1, 0.0], [-0.12, -0.1, 0.0]])
UP = np.tile([0.0, 0.0, 1.0], (4, 1))
REG = ContactQpSettings().weight_lambda / ContactQpSettings().weight_acc


def _state(seed=1):
    rng = np.random.default_rng(seed)
    return RigidBodyState(
        position_m=np.array([0.05, -0.02, 0.9]),
        rotation=so3_exp(0.3 * rng.normal(size=3)),
        linear_velocity_mps=rng.normal(size=3),
        angular_velocity_radps=rng.normal(size=3),
    )


def _stance(active):
    """StanceData of FEET on flat ground for the given active flags, with its solver."""
    solver = OsqpStanceSolver(4 * int(active.sum()), AdmmSchedule(**_schedule_fields()))
    maps = stance_maps(FEET, UP, active, 1.0, BODY.mass_kg)
    stance = StanceData(
        active=active.copy(),
        points_m=FEET.copy(),
        normals=UP.copy(),
        maps=maps,
        triu_rows=solver.triu_rows,
        triu_cols=solver.triu_cols,
        scale=np.empty(maps.shape[1]),
        p_values=solver.p_values,
        lin=solver.lin,
    )
    return stance, solver


def _schedule_fields():
    s = ContactQpSettings()
    names = [f.name for f in dataclasses.fields(AdmmSchedule)]
    return {name: getattr(s, name) for name in names}


@pytest.mark.parametrize("active", [np.ones(4, bool), np.array([True, True, False, False])])
def test_prepare_qp_writes_the_jacobi_scaled_p_and_q_of_the_dense_problem(active):
    state, qdd_des, wrench = _state(), np.array([0.3, -0.2, 1.0, 2.0, -1.0, 0.5]), np.zeros(6)
    wrench[:3] = [20.0, 0.0, -5.0]
    stance, _ = _stance(active)
    problem = ContactProblem(qdd_des, FEET, active, UP, wrench)
    free = np.empty(6)
    code = prepare_qp(
        tuple(BODY.record),
        tuple(state.record),
        tuple(problem),
        tuple(CostScaling(reg=REG, cost_scale=COST_SCALE)),
        tuple(stance),
        free,
    )
    assert code == READY
    # Dense oracle: A = M^-1 G on the active edges, c = M^-1 (w - b).
    minv = np.linalg.inv(mass_matrix(BODY, state.rotation))
    edges = friction_pyramid(UP[active], 1.0)
    a = minv @ contact_wrench_map(state.position_m, FEET[active], edges)
    c = minv @ (wrench - bias_wrench(BODY, state))
    np.testing.assert_allclose(free, c, rtol=1e-12, atol=1e-12)
    d = 1.0 / np.sqrt(np.sum(a * a, axis=0) + REG)
    np.testing.assert_allclose(stance.scale, d, rtol=1e-12)
    hessian = COST_SCALE * d[:, None] * (a.T @ a + REG * np.eye(len(d))) * d[None, :]
    n = len(d)
    np.testing.assert_allclose(
        stance.p_values[:-1], hessian[stance.triu_rows, stance.triu_cols], rtol=1e-9, atol=1e-9
    )
    np.testing.assert_allclose(stance.lin[:n], COST_SCALE * d * (a.T @ (c - qdd_des)), rtol=1e-9)
    # contact_outputs of any z >= 0: qdd = A lambda + c, wrench G lambda, forces V lambda.
    z = np.append(np.random.default_rng(2).uniform(0.0, 3.0, n), 0.0)
    outputs, finite = contact_outputs(z, stance.maps, stance.scale, free, state.position_m)
    weights = d * z[:n]
    assert finite
    np.testing.assert_allclose(outputs[:6], a @ weights + c, rtol=1e-9, atol=1e-9)
    gen = contact_wrench_map(state.position_m, FEET[active], edges)
    np.testing.assert_allclose(outputs[6:12], gen @ weights, rtol=1e-9, atol=1e-9)
    forces = outputs[12:].reshape(4, 3)
    np.testing.assert_array_equal(forces[~active], 0.0)
    np.testing.assert_allclose(
        forces[active], np.einsum("nk,nkj->nj", weights.reshape(-1, 4), edges), atol=1e-12
    )


def test_kernels_reject_records_in_the_wrong_slot_or_of_the_wrong_shape():
    state, active = _state(), np.ones(4, bool)
    stance, _ = _stance(active)
    problem = ContactProblem(np.zeros(6), FEET, active, UP, np.zeros(6))
    cost = tuple(CostScaling(reg=REG, cost_scale=COST_SCALE))
    body = tuple(BODY.record)
    # The body record where the state belongs (a wiring slip): refused, not misread.
    with pytest.raises(TypingError):
        prepare_qp(body, body, tuple(problem), cost, tuple(stance), np.empty(6))
    # A stance record whose maps are 1-D.
    flat_maps = stance._replace(maps=stance.maps.ravel())
    with pytest.raises(TypingError):
        prepare_qp(body, tuple(state.record), tuple(problem), cost, tuple(flat_maps), np.empty(6))


def test_state_record_shares_the_state_arrays_and_the_state_cannot_be_rebound():
    state = _state()
    record = state.record
    integrate(BODY, state, np.zeros(6), 1 / 120)
    for name in record._fields:
        assert getattr(record, name) is getattr(state, name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.position_m = np.zeros(3)
    assert BODY.record.mass_kg == BODY.mass_kg
    np.testing.assert_array_equal(
        BODY.record.inertia_body_inv, np.linalg.inv(np.diag([3.1, 2.6, 0.7]))
    )
