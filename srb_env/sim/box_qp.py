"""Exact compiled solver of the contact QP in its box-constrained least-squares form.

The contact QP (:mod:`srb_env.sim.contact_qp`, docs/simulation.md) is, in the weights
lambda (N) of the active points' friction-pyramid edges, exactly

    min_x  ||A x + c - t||^2 + r ||x||^2,    0 <= x <= u

with ``A = M^-1 G`` (m, n) (acceleration per unit edge weight), ``c`` (m,) the free
acceleration, ``t`` (m,) the desired one (qdd_des), ``r = w_l / w_a`` (> 0) and ``u``
(n,) the upper bounds (inf: none). m = 6 and n = 4 x active points <= 16 in the SRB.
Because ``r > 0`` the problem is strictly convex: the minimiser is unique, and the
KKT conditions characterise it. With ``g = 2 (A^T (A x + c - t) + r x)``:

    g_j = 0 where 0 < x_j < u_j,   g_j >= 0 where x_j = 0,   g_j <= 0 where x_j = u_j.

:func:`solve_box_qp` finds it with a primal active-set method of the bounded-variable
least-squares kind (Stark and Parker's BVLS, on the normal equations). It works in the
Jacobi-scaled variable ``z = x / d``, ``d_j = (|A_j|^2 + r)^-1/2``, as OSQP's path does:
the Hessian ``H = D (A^T A + r I) D`` then has a unit diagonal, and with
``h = D A^T (t - c)`` the cost's gradient in z is ``2 (H z - h) = D g``; at z = 0 its entries
are bounded by ``2 |t - c|`` (the scaled columns have norm <= 1), the scale of the KKT
test. Each iteration solves the equality-constrained problem on the current free set F
(variables off their bounds) by a Cholesky factorisation of ``H_FF`` (at most n x n):

1. Crash: from the warm-start guess of which variables sit at which bound (all free when
   starting cold), solve on F; variables that leave their box go to the bound they cross;
   repeat until the free solution is inside the box. This gives a feasible subspace
   minimiser, the exact optimum when the guess was right (1 iteration).
2. Main loop: if no bound variable's gradient points into the box by more than the
   tolerance, stop (converged). Otherwise free the most violating one and solve on the new
   F; if the free solution leaves the box, step towards it only as far as the box allows,
   the blocking variable goes to its bound, and solve again (the cost never increases).

Every iterate of the main loop is feasible, and the result is clipped onto the box once
more (against rounding), so it is always a feasible point; a non-finite input returns
zero weights. The status says which (:class:`BoxQpStatus`), and ``kkt_error`` measures the
scaled KKT violation of what is returned.

Warm start: the result's ``bound_state`` (-1 at 0, +1 at u, 0 free), fed back in as the
next call's ``warm_state``. When consecutive steps of one stance share it, a warm solve
takes one factorisation; any guess, even a wrong one, gives the same minimiser (only the
iteration count changes).

**Accuracy.** The Cholesky factorisation is backward stable, so the free-set equations hold
to round-off; the returned points of the recorded corpus (tests/test_box_qp.py) meet the KKT
conditions to 2.4e-15 of ``|t - c|`` (``kkt_tol`` 1e-12 leaves a margin of 400), and agree
with scipy's BVLS to 1e-13 of m g in the total wrench and 1e-9 of m g in the point forces.
The tolerance is tight on purpose: the null-space directions of ``A`` (internal forces
between the contact points) are held by ``r`` alone (eigenvalues ~1e-7 of H's unit
diagonal), so a bound variable left at its bound with a gradient violation of 1e-9 can move
the point forces by 1e-2 of the weights without changing the acceleration.
"""

from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np
from numba import njit


class BoxQpStatus(enum.IntEnum):
    """What :func:`solve_box_qp` returned (``BoxQpResult.status``)."""

    #: The KKT conditions hold within the tolerance: the exact minimiser (to round-off).
    CONVERGED = 0
    #: The iteration cap was reached: the weights are the last (feasible) iterate, not the
    #: minimiser.
    MAX_ITER = 1
    #: The main loop could not free any violating variable (a degenerate or ill-posed
    #: problem past round-off): the weights are feasible, ``kkt_error`` says how far off.
    STALLED = 2
    #: A non-finite entry in ``acc_map``, ``free_acc`` or ``target_acc`` (or an overflow in
    #: the data): zero weights (feasible).
    NON_FINITE_INPUT = 3
    #: Inconsistent shapes, ``reg`` not finite and > 0, an upper bound < 0 or NaN, or a
    #: ``warm_state`` entry outside {-1, 0, 1}: zero weights.
    INVALID_INPUT = 4


class BoxQp(NamedTuple):
    """One problem ``min ||A x + c - t||^2 + r ||x||^2, 0 <= x <= u`` (module docstring).

    Attributes:
        acc_map: (m, n) A, e.g. the acceleration per unit edge weight M^-1 G ((m/s^2)/N in
            the linear rows, (rad/s^2)/N in the angular ones); C-contiguous float64.
        free_acc: (m,) c, the acceleration without contact force (m/s^2, rad/s^2).
        target_acc: (m,) t, the desired acceleration qdd_des (m/s^2, rad/s^2).
        upper: (n,) u >= 0, upper bounds of x (N); np.inf for none, 0 fixes x_j = 0.
        reg: r = w_l / w_a > 0, the regulariser of ||x||^2 ((m/s^2 / N)^2).
    """

    acc_map: np.ndarray
    free_acc: np.ndarray
    target_acc: np.ndarray
    upper: np.ndarray
    reg: float


class BoxQpSettings(NamedTuple):
    """Solver settings.

    Attributes:
        max_iter: cap on the Cholesky factorisations (iterations) per solve, >= 1.
        kkt_tol: tolerance on the KKT violation of the scaled gradient ``(H z - h)_j``,
            relative to ``|t - c|_2`` (module docstring).
    """

    max_iter: int = 100
    kkt_tol: float = 1e-12


class BoxQpResult(NamedTuple):
    """Result of :func:`solve_box_qp`.

    Attributes:
        weights: (n,) x, always finite and inside [0, u] (zero on non-finite or invalid
            input).
        bound_state: (n,) int8, -1 where x_j = 0 is active, +1 where x_j = u_j, 0 free:
            the next solve's ``warm_state``.
        iterations: Cholesky factorisations (subspace solves) made.
        status: a :class:`BoxQpStatus` value (int).
        kkt_error: max over j of the KKT violation of ``(H z - h)_j`` at ``weights``,
            relative to ``|t - c|_2``; converged means <= ``kkt_tol``; inf on non-finite
            or invalid input.
    """

    weights: np.ndarray
    bound_state: np.ndarray
    iterations: int
    status: int
    kkt_error: float


_CONVERGED = int(BoxQpStatus.CONVERGED)
_MAX_ITER = int(BoxQpStatus.MAX_ITER)
_STALLED = int(BoxQpStatus.STALLED)
_NON_FINITE_INPUT = int(BoxQpStatus.NON_FINITE_INPUT)
_INVALID_INPUT = int(BoxQpStatus.INVALID_INPUT)

#: Added to the KKT scale so that t = c (zero gradient at x = 0) still has a tolerance.
_TINY = 1e-300


@njit(cache=True)
def _scaled_data(problem: BoxQp, hess: np.ndarray, lin: np.ndarray, scale: np.ndarray) -> float:
    """H = D (A^T A + r I) D, h = D A^T (t - c) and d into the buffers; returns |t - c|_2
    (NaN or inf if any of A, c, t is not finite)."""
    acc_map = problem.acc_map
    m, n = acc_map.shape
    resid = problem.target_acc - problem.free_acc
    total = 0.0
    for i in range(m):
        total += resid[i] * resid[i]
    for j in range(n):
        norm_sq = problem.reg
        dot = 0.0
        for i in range(m):
            norm_sq += acc_map[i, j] * acc_map[i, j]
            dot += acc_map[i, j] * resid[i]
        scale[j] = 1.0 / math.sqrt(norm_sq)
        lin[j] = scale[j] * dot
        total += norm_sq + dot  # NaN or inf propagate into the returned norm check
    for j in range(n):
        hess[j, j] = 1.0  # d_j^2 (|A_j|^2 + r) = 1 exactly
        for k in range(j):
            acc = 0.0
            for i in range(m):
                acc += acc_map[i, j] * acc_map[i, k]
            hess[j, k] = hess[k, j] = scale[j] * scale[k] * acc
    if not math.isfinite(total):
        return math.nan
    norm = 0.0
    for i in range(m):
        norm += resid[i] * resid[i]
    return math.sqrt(norm)


@njit(cache=True)
def _subspace_solve(  # noqa: C901 (one step of the active-set method, kept whole in the compiled loop)
    hess: np.ndarray,
    lin: np.ndarray,
    z: np.ndarray,
    state: np.ndarray,
    free: np.ndarray,
    chol: np.ndarray,
    out: np.ndarray,
) -> bool:
    """Minimiser over the free variables (state 0) with the others fixed at z: solves
    ``H_FF y_F = h_F - H_FB z_B`` by Cholesky; writes y_F into ``out`` at the free indices
    (``out`` equals z elsewhere). Returns False if the factorisation breaks down."""
    n = len(z)
    k = 0
    for j in range(n):
        if state[j] == 0:
            free[k] = j
            k += 1
    for j in range(n):
        out[j] = z[j]
    if k == 0:
        return True
    # Right-hand side h_F - H_FB z_B (z_B at 0 or u).
    rhs = np.empty(k)
    for a in range(k):
        i = free[a]
        acc = lin[i]
        for j in range(n):
            if state[j] != 0:
                acc -= hess[i, j] * z[j]
        rhs[a] = acc
    # Cholesky H_FF = L L^T (lower triangle of chol), then forward and back substitution.
    for a in range(k):
        for b in range(a + 1):
            acc = hess[free[a], free[b]]
            for c in range(b):
                acc -= chol[a, c] * chol[b, c]
            if a == b:
                if not acc > 0.0:
                    return False
                chol[a, a] = math.sqrt(acc)
            else:
                chol[a, b] = acc / chol[b, b]
    for a in range(k):
        acc = rhs[a]
        for c in range(a):
            acc -= chol[a, c] * rhs[c]
        rhs[a] = acc / chol[a, a]
    for a in range(k - 1, -1, -1):
        acc = rhs[a]
        for c in range(a + 1, k):
            acc -= chol[c, a] * rhs[c]
        rhs[a] = acc / chol[a, a]
    for a in range(k):
        out[free[a]] = rhs[a]
    return True


@njit(cache=True)
def _violations(
    hess: np.ndarray,
    lin: np.ndarray,
    z: np.ndarray,
    upper: np.ndarray,
    state: np.ndarray,
    grad: np.ndarray,
) -> None:
    """Per variable, how far the scaled gradient ``H z - h`` breaks its KKT condition into
    ``grad``: |g_j| if free, max(-g_j, 0) at 0, max(g_j, 0) at u, 0 if fixed (u_j = 0)."""
    n = len(z)
    for i in range(n):
        acc = -lin[i]
        for j in range(n):
            acc += hess[i, j] * z[j]
        if upper[i] == 0.0:
            grad[i] = 0.0
        elif state[i] == 0:
            grad[i] = abs(acc)
        elif state[i] < 0:
            grad[i] = max(-acc, 0.0)
        else:
            grad[i] = max(acc, 0.0)


@njit(cache=True)
def _invalid(problem: BoxQp, n: int, warm_state: np.ndarray) -> bool:
    """Shapes, the regulariser, the bounds and the warm state are unusable."""
    m = problem.acc_map.shape[0]
    if (
        problem.free_acc.shape[0] != m
        or problem.target_acc.shape[0] != m
        or problem.upper.shape[0] != n
        or warm_state.shape[0] != n
    ):
        return True
    if not (math.isfinite(problem.reg) and problem.reg > 0.0):
        return True
    for j in range(n):
        if not problem.upper[j] >= 0.0 or not -1 <= warm_state[j] <= 1:
            return True
    return False


@njit(cache=True)
def _descend(  # noqa: C901 (one step of the active-set method, kept whole in the compiled loop)
    hess: np.ndarray,
    lin: np.ndarray,
    upper: np.ndarray,
    z: np.ndarray,
    state: np.ndarray,
    work: tuple,
    entering: int,
    budget: int,
) -> tuple[int, int, bool]:
    """From the feasible z, move towards the free set's minimiser as far as the box allows,
    send the blocking variable to its bound, and repeat until the minimiser is inside.

    Returns (iterations, code, progressed): code 0 at the free set's minimiser, 1 if
    ``entering`` (just freed) went straight back to its bound without progress, 2 if the
    factorisation broke down, 3 if the budget ran out.
    """
    free, chol, trial = work
    n = len(z)
    iterations, progressed = 0, False
    while True:
        if iterations >= budget:
            return iterations, 3, progressed
        iterations += 1
        if not _subspace_solve(hess, lin, z, state, free, chol, trial):
            return iterations, 2, progressed
        # The longest step towards the free minimiser that stays in the box.
        step, leaving, leaving_state = 1.0, -1, 0
        for j in range(n):
            if state[j] != 0:
                continue
            if trial[j] < 0.0:
                ratio = z[j] / (z[j] - trial[j])
                if ratio < step:
                    step, leaving, leaving_state = ratio, j, -1
            elif trial[j] > upper[j]:
                ratio = (upper[j] - z[j]) / (trial[j] - z[j])
                if ratio < step:
                    step, leaving, leaving_state = ratio, j, 1
        if step > 0.0:
            progressed = True
        for j in range(n):
            if state[j] == 0:
                z[j] += step * (trial[j] - z[j])
        if leaving < 0:
            return iterations, 0, progressed
        state[leaving] = leaving_state
        z[leaving] = 0.0 if leaving_state < 0 else upper[leaving]
        if leaving == entering and not progressed:
            return iterations, 1, progressed


@njit(cache=True)
def solve_box_qp(  # noqa: C901 (the active-set method: crash, free, step; one compiled loop)
    problem: BoxQp, warm_state: np.ndarray, settings: BoxQpSettings
) -> BoxQpResult:
    """The minimiser of ``problem`` (module docstring), warm started from a guess.

    Args:
        problem: A, c, t, u, r (:class:`BoxQp`).
        warm_state: (n,) int8 guess of the bound state: a previous result's
            ``bound_state``, or zeros (all free) to start cold. +1 where u_j is inf
            counts as free.
        settings: iteration cap and KKT tolerance (:class:`BoxQpSettings`).

    Returns:
        :class:`BoxQpResult`: weights (always finite and feasible, see the status), the
        bound state for the next warm start, iterations, status, KKT error.
    """
    n = problem.acc_map.shape[1]
    weights = np.zeros(n)
    state = np.full(n, -1, dtype=np.int8)
    if _invalid(problem, n, warm_state):
        return BoxQpResult(weights, state, 0, _INVALID_INPUT, math.inf)
    hess = np.empty((n, n))
    lin = np.empty(n)
    scale = np.empty(n)
    norm = _scaled_data(problem, hess, lin, scale)
    if not math.isfinite(norm):
        return BoxQpResult(weights, state, 0, _NON_FINITE_INPUT, math.inf)
    tol = settings.kkt_tol * norm + _TINY
    upper = np.empty(n)  # u / d, the box of z
    z = np.zeros(n)
    for j in range(n):
        upper[j] = problem.upper[j] / scale[j]
        state[j] = warm_state[j]
        if upper[j] == 0.0 or (state[j] > 0 and upper[j] == math.inf):
            state[j] = -1 if upper[j] == 0.0 else 0
        if state[j] > 0:
            z[j] = upper[j]
    work = (np.empty(n, dtype=np.int64), np.empty((n, n)), np.empty(n))
    trial = work[2]
    grad = np.empty(n)
    iterations = 0
    status = _CONVERGED
    # 1. Crash: solve on the guessed free set and drop every variable that leaves the box
    # onto the bound it crosses, until the free set's minimiser is inside the box.
    while True:
        if iterations >= settings.max_iter:
            status = _MAX_ITER
            break
        iterations += 1
        if not _subspace_solve(hess, lin, z, state, work[0], work[1], trial):
            status = _STALLED
            break
        moved = False
        for j in range(n):
            if state[j] == 0:
                if trial[j] < 0.0:
                    state[j], z[j], moved = -1, 0.0, True
                elif trial[j] > upper[j]:
                    state[j], z[j], moved = 1, upper[j], True
                else:
                    z[j] = trial[j]
        if not moved:
            break
    # 2. Main loop: free the most violating bound variable, keep every iterate feasible.
    blocked = np.zeros(n, dtype=np.bool_)  # freed without progress since the last step
    while status == _CONVERGED:
        _violations(hess, lin, z, upper, state, grad)
        worst, entering = tol, -1
        for j in range(n):
            if state[j] != 0 and not blocked[j] and grad[j] > worst:
                worst, entering = grad[j], j
        if entering < 0:
            break
        if iterations >= settings.max_iter:
            status = _MAX_ITER
            break
        state[entering] = 0
        used, code, progressed = _descend(
            hess, lin, upper, z, state, work, entering, settings.max_iter - iterations
        )
        iterations += used
        if code == 1:
            # Its gradient said "free me" but the free minimiser sends it straight back out
            # (round-off at a degenerate vertex): skip it until the next progress.
            blocked[entering] = True
        elif code == 2:
            status = _STALLED
        elif code == 3:
            status = _MAX_ITER
        if progressed:
            blocked[:] = False
    for j in range(n):
        z[j] = min(max(z[j], 0.0), upper[j])  # against round-off in the steps
        # (u / d) d need not round to u: the bound itself, and a clip in x's units.
        weights[j] = problem.upper[j] if state[j] > 0 else z[j] * scale[j]
        weights[j] = min(weights[j], problem.upper[j])
        if not math.isfinite(weights[j]):  # overflow of data that were finite
            weights[:] = 0.0
            state[:] = -1
            return BoxQpResult(weights, state, iterations, _NON_FINITE_INPUT, math.inf)
    _violations(hess, lin, z, upper, state, grad)
    error = 0.0
    for j in range(n):
        error = max(error, grad[j])
    error /= norm + _TINY
    if status == _CONVERGED and error > settings.kkt_tol:
        status = _STALLED
    return BoxQpResult(weights, state, iterations, status, error)
