"""One policy step of the simulation as one compiled call, for the box-QP path.

With ``SimConfig.qp_solver == "box"`` nothing inside a QP step needs Python any more (the
OSQP path calls osqp's extension from Python), so :func:`policy_step` runs all of a
policy step's QP steps in one compiled call. Each QP step is the one of
:meth:`srb_env.sim.simulation.Simulation.step`'s loop, composed of the same kernels:

1. each foot's next touch-down (:func:`srb_env.reference.schedule.next_touchdowns`);
2. the feet, the contact points and the desired acceleration
   (:func:`srb_env.sim.substep.substep_inputs`, eq. 1-4 and the PD law);
3. the push in progress as a wrench (:func:`srb_env.sim.rigid_body.wrench_of_point_force`);
4. the contact QP on the box path (:func:`srb_env.sim.box_stance_solver.solve_box_contact`:
   free acceleration, stance cache, QP data, the warm-started exact solve, outputs);
5. the integration under the contact wrench plus the push
   (:func:`srb_env.sim.rigid_body.integrate_arrays`), and tau += phase rate x dt.

:class:`PolicyStep` binds the kernel to the simulation's records
(:func:`srb_env.compiled.specialise`) and turns its result into what ``Simulation.step``
returns. The trajectory equals the Python loop's over ``ContactQp(solver="box")`` to
round-off (tested: the two differ only in how a push point ``p + R r`` is summed).
"""

from __future__ import annotations

import copy
from typing import NamedTuple

import numpy as np
from numba import njit

from srb_env.compiled import specialise
from srb_env.reference.schedule import TouchdownTable, next_touchdowns, touchdown_table
from srb_env.reference.srb_reference import ReferenceSRB
from srb_env.sim.box_stance_solver import (
    BAD_INPUT,
    BALLISTIC,
    PROJECTED,
    BoxContactSettings,
    BoxStanceCache,
    solve_box_contact,
)
from srb_env.sim.contact_qp import ContactQp, ContactSolution, box_solution, raise_non_finite
from srb_env.sim.contact_qp_kernels import ContactProblem
from srb_env.sim.feet import ContactGeometry, FeetState
from srb_env.sim.reference_clock import NO_ANCHOR, Anchor
from srb_env.sim.rigid_body import BodyRecord, StateRecord, integrate_arrays, wrench_of_point_force
from srb_env.sim.substep import Control, SubstepConstants, substep_inputs
from srb_env.spatial import mat3_vec


class PolicyStepConstants(NamedTuple):
    """What :func:`policy_step` reads and never writes, fixed between configurations.

    Attributes:
        substep: the per-QP-step constants of :func:`srb_env.sim.substep.substep_inputs`.
        touchdowns: the reference's touch-down schedule.
        body: the SRB's inertial parameters.
        qp: the box path's constants (friction, regulariser, solver settings).
        substeps: QP steps per policy step.
        dt_s: one QP step (s).
    """

    substep: SubstepConstants
    touchdowns: TouchdownTable
    body: BodyRecord
    qp: BoxContactSettings
    substeps: int
    dt_s: float


class PolicyStepBuffers(NamedTuple):
    """What :func:`policy_step` updates in place besides the body state (N contact points).

    Attributes:
        feet: the feet (advanced).
        contacts: the contact points, normals and active flags (written).
        cache: the box path's stance cache and warm starts (``ContactQp.box_cache``).
        outputs: (12 + 3N,) the last QP step's packed outputs (acceleration, contact
            wrench, point forces; ``contact_outputs``'s layout).
        push_now: (6,) the push force (N) and its world point (m) in the last QP step.
        qdd_des: (6,) the last QP step's desired acceleration.
        external_wrench: (6,) the last QP step's push wrench (zero without a push).
    """

    feet: FeetState
    contacts: ContactGeometry
    cache: BoxStanceCache
    outputs: np.ndarray
    push_now: np.ndarray
    qdd_des: np.ndarray
    external_wrench: np.ndarray


class PushInput(NamedTuple):
    """The push in progress (``Simulation.push``).

    Attributes:
        force_n: (3,) force, world frame (N).
        point_body_m: (3,) point of application, body frame relative to the COM (m).
        steps_left: QP steps it still acts (0: none).
    """

    force_n: np.ndarray
    point_body_m: np.ndarray
    steps_left: int


@njit(cache=True)
def policy_step(
    constants: PolicyStepConstants,
    state: StateRecord,
    buffers: PolicyStepBuffers,
    control: Control,
    anchor: Anchor,
    tau_s: float,
    push: PushInput,
) -> tuple[float, int, int, int, int, int, bool, bool]:
    """All QP steps of one policy step (module docstring); the state, the feet, the
    contacts and the cache are advanced in place.

    Args:
        constants: reference, terrain, gains, feet filter, schedule, body, QP constants.
        state: the SRB state (advanced).
        buffers: feet, contacts, QP cache and the last QP step's outputs (written).
        control: the policy step's control.
        anchor: where the reference is moved for this policy step.
        tau_s: the reference time tau at the start (s).
        push: the push in progress.

    Returns:
        (tau_s, push_steps_left, outcome, box_status, iterations, total_iterations,
        fallback, pushed): tau and the push's steps left after the step; the last QP
        step's outcome (``box_stance_solver`` codes), box status and iterations; the
        iterations over all QP steps; whether any QP step fell back; whether the last QP
        step was pushed. On ``BAD_INPUT`` the call stops before that QP step's
        integration (``buffers`` hold its desired acceleration and wrench).
    """
    feet, contacts = buffers.feet, buffers.contacts
    steps_left = push.steps_left
    outcome, status, iterations, total = 0, -1, 0, 0
    fallback, pushed = False, False
    for _ in range(constants.substeps):
        touchdowns = next_touchdowns(tau_s, constants.touchdowns)
        qdd_des = substep_inputs(
            tau_s, touchdowns, constants.substep, anchor, state, control, feet, contacts
        )
        for i in range(6):  # (element loops compile faster than slices)
            buffers.qdd_des[i] = qdd_des[i]
        wrench = buffers.external_wrench
        pushed = steps_left > 0
        if pushed:
            steps_left -= 1
            arm = mat3_vec(state.rotation, push.point_body_m)
            point = np.empty(3)
            for i in range(3):
                point[i] = state.position_m[i] + arm[i]
            push_wrench = wrench_of_point_force(state.position_m, push.force_n, point)
            for i in range(6):
                wrench[i] = push_wrench[i]
            for i in range(3):
                buffers.push_now[i] = push.force_n[i]
                buffers.push_now[3 + i] = point[i]
        else:
            wrench[:] = 0.0
        problem = ContactProblem(
            qdd_des, contacts.points_m, contacts.active, contacts.normals, wrench
        )
        outputs, outcome, status, iterations = solve_box_contact(
            constants.body, state, problem, constants.qp, buffers.cache
        )
        if outcome == BAD_INPUT:
            return tau_s, steps_left, outcome, status, iterations, total, fallback, pushed
        fallback |= outcome == PROJECTED or outcome == BALLISTIC
        total += iterations
        for i in range(outputs.shape[0]):
            buffers.outputs[i] = outputs[i]
        # The wrench held over the step: the contacts' plus the push (gravity is added by
        # the integrator), so the step's momentum change is exactly its impulse.
        held = np.empty(6)
        for i in range(6):
            held[i] = outputs[6 + i] + wrench[i]
        integrate_arrays(constants.body, state, held, constants.dt_s)
        tau_s += control.phase_rate * constants.dt_s
    return tau_s, steps_left, outcome, status, iterations, total, fallback, pushed


class PolicyStepResult(NamedTuple):
    """What one :class:`PolicyStep` call did.

    Attributes:
        contact: the last QP step's solution.
        fallback: any QP step fell back (projected or ballistic).
        qp_iterations: the box solver's factorisations over the QP steps.
        tau_s: the reference time after the step (s).
        push_steps_left: QP steps the push still acts.
        push_now: the push force and its world point in the last QP step (new arrays),
            or None when it was not pushed.
    """

    contact: ContactSolution
    fallback: bool
    qp_iterations: int
    tau_s: float
    push_steps_left: int
    push_now: tuple[np.ndarray, np.ndarray] | None


class PolicyStep:
    """:func:`policy_step` bound to one simulation's records (a thin owner of the buffers).

    Args:
        constants: the simulation's substep constants.
        ref: the reference (its touch-down schedule).
        qp: the simulation's contact QP, ``settings.solver == "box"`` (its box constants
            and cache are shared: ``qp.reset()`` restarts the warm starts of both paths).
        feet: the feet's live record.
        contacts: the contact buffers.
        timing: (QP steps per policy step, one QP step in s).
        state: an example state record (the types to bind to).
    """

    def __init__(
        self,
        constants: SubstepConstants,
        ref: ReferenceSRB,
        qp: ContactQp,
        feet: FeetState,
        contacts: ContactGeometry,
        timing: tuple[int, float],
        state: StateRecord,
    ):
        if qp.settings.solver != "box":
            raise ValueError(f"PolicyStep needs the box solver, got {qp.settings.solver!r}")
        substeps, dt_s = timing
        self._constants = PolicyStepConstants(
            constants, touchdown_table(ref), qp.params.record, qp.box_settings, substeps, dt_s
        )
        n_rows = qp.box_cache.maps.shape[0]
        self._buffers = PolicyStepBuffers(
            feet, contacts, qp.box_cache, np.zeros(n_rows), np.zeros(6), np.zeros(6), np.zeros(6)
        )
        example_push = PushInput(np.zeros(3), np.zeros(3), 0)
        example_control = Control(np.zeros((2, 2)), np.zeros(6), 1.0)
        self._kernel = specialise(
            policy_step,
            self._constants,
            state,
            self._buffers,
            example_control,
            NO_ANCHOR,
            0.0,
            example_push,
        )

    def rebound(self, constants: SubstepConstants, qp: ContactQp) -> PolicyStep:
        """This step with other values of the same records: ``constants`` and ``qp``'s
        box constants (a controller's gains, capture term, path pull or contact limits in
        a transition, its clip unchanged). The compiled kernel, the touch-down table and
        the buffers are kept: nothing is dispatched or computed again."""
        step = copy.copy(self)
        step._constants = self._constants._replace(substep=constants, qp=qp.box_settings)
        return step

    def __call__(
        self,
        state: StateRecord,
        control: Control,
        anchor: Anchor,
        tau_s: float,
        push: PushInput,
    ) -> PolicyStepResult:
        """Run the policy step (module docstring).

        Raises:
            ValueError: a non-finite input of a QP step, named (as ``ContactQp.solve``).
        """
        buffers = self._buffers
        tau_s, steps_left, outcome, status, iterations, total, fallback, pushed = self._kernel(
            self._constants, state, buffers, control, anchor, tau_s, push
        )
        if outcome == BAD_INPUT:
            self.raise_bad_input(state)
        return PolicyStepResult(
            self.solution(outcome, status, iterations),
            bool(fallback),
            int(total),
            float(tau_s),
            int(steps_left),
            (push.force_n, self.last_push_point_m()) if pushed else None,
        )

    @property
    def constants(self) -> PolicyStepConstants:
        """What the kernel reads (for a kernel that composes :func:`policy_step`)."""
        return self._constants

    @property
    def buffers(self) -> PolicyStepBuffers:
        """What the kernel writes (for a kernel that composes :func:`policy_step`)."""
        return self._buffers

    def solution(self, outcome: int, status: int, iterations: int) -> ContactSolution:
        """The last QP step's solution (new arrays) from the kernel's codes."""
        return box_solution(self._buffers.outputs.copy(), outcome, status, iterations)

    def last_forces_n(self) -> np.ndarray:
        """(N, 3) the last QP step's point forces (a view of the outputs buffer)."""
        return self._buffers.outputs[12:].reshape(-1, 3)

    def last_push_point_m(self) -> np.ndarray:
        """(3,) the world point of the last QP step's push (a new array)."""
        return self._buffers.push_now[3:].copy()

    def raise_bad_input(self, state: StateRecord) -> None:
        """The error of a kernel call that stopped on ``BAD_INPUT``: the non-finite inputs
        of that QP step, named (as ``ContactQp.solve``).

        Raises:
            ValueError: always.
        """
        buffers = self._buffers
        contacts = buffers.contacts
        raise_non_finite(
            state,
            ContactProblem(
                buffers.qdd_des,
                contacts.points_m,
                contacts.active,
                contacts.normals,
                buffers.external_wrench,
            ),
        )
        raise ValueError("a QP step's inputs are not finite")  # (not reached)
