"""Reference implementations of the contact QP, used only by tests and benchmarks.

They solve the QP of :mod:`srb_env.sim.contact_qp` in its original variables with plain
numpy and scipy (no OSQP, no Jacobi scaling, no caching), so they check the package's
formulation rather than repeat it.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize

from srb_env.sim.contact_qp import ContactQpSettings
from srb_env.sim.friction_geometry import EDGES_PER_POINT, friction_pyramid
from srb_env.sim.rigid_body import RigidBodyParams, RigidBodyState, bias_wrench, mass_matrix


def contact_wrench_map(
    position_m: np.ndarray, points_m: np.ndarray, edges: np.ndarray
) -> np.ndarray:
    """G = J^T V, (6, 4N): wrench about the COM per unit weight of each pyramid edge.

    Column 4i+k is ``(e_ik, (c_i - p) x e_ik)``.

    Args:
        position_m: (3,) COM position p, world frame.
        points_m: (N, 3) contact points c_i, world frame.
        edges: (N, 4, 3) unit edge directions.
    """
    lever = np.broadcast_to((points_m - position_m)[:, None, :], edges.shape)
    out = np.empty((6, edges.shape[0] * EDGES_PER_POINT))
    out[:3] = edges.reshape(-1, 3).T
    out[3:] = np.cross(lever.reshape(-1, 3), edges.reshape(-1, 3)).T
    return out


def bvls_reference(
    body: RigidBodyParams,
    state: RigidBodyState,
    qdd_des: np.ndarray,
    points_m: np.ndarray,
    active: np.ndarray,
    normals: np.ndarray,
    settings: ContactQpSettings | None = None,
    external_wrench: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact optimum of the same QP by scipy's bounded least squares (BVLS, tol 1e-12),
    with ``settings``' yaw weight.

    ``external_wrench`` (6,) is an extra wrench (N, N m about the COM), None for none.

    Returns:
        Point forces (N, 3) N, the total contact wrench (6,) about the COM, and the
        acceleration (6,), all world frame.
    """
    s = settings or ContactQpSettings()
    minv = np.linalg.inv(mass_matrix(body, state.rotation))
    edges = (
        friction_pyramid(np.asarray(normals, float), s.friction_mu)
        * np.asarray(active, bool)[:, None, None]
    )
    a = minv @ contact_wrench_map(state.position_m, points_m, edges)
    extra = np.zeros(6) if external_wrench is None else np.asarray(external_wrench, float)
    c = minv @ (extra - bias_wrench(body, state))
    n = a.shape[1]
    # The cost's weights W^1/2: the yaw row (world z angular acceleration) by sqrt(w_yaw).
    row_weights = np.ones(6)
    row_weights[5] = np.sqrt(s.yaw_weight)
    ref = scipy.optimize.lsq_linear(
        np.vstack([row_weights[:, None] * a, np.sqrt(s.weight_lambda / s.weight_acc) * np.eye(n)]),
        np.concatenate([row_weights * (qdd_des - c), np.zeros(n)]),
        bounds=(0.0, np.inf),
        method="bvls",
        tol=1e-12,
    )
    forces = np.einsum("nk,nkj->nj", ref.x.reshape(-1, EDGES_PER_POINT), edges)
    return forces, np.linalg.inv(minv) @ (a @ ref.x), a @ ref.x + c
