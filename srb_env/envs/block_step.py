"""A block of box-path envs stepped in one compiled call: a vector env worker's envs.

:meth:`SRBTrackEnv.step_into` is one compiled call per env (:mod:`srb_env.envs.
compiled_step`) with about 20 us of Python around it: the checks, the inputs' records,
the commit of the simulation's state, the wrappers. :class:`BlockStep` steps all of a
worker's envs with one call of :func:`block_step`, which loops :func:`~srb_env.envs.
compiled_step.env_step` over the envs' records (:class:`~srb_env.envs.compiled_step.
EnvSlot`, held in a numba typed list, so a call unboxes one object, not each env's 40
arrays) and their per-step scalars (tau, the push's steps left, the heading command, the
step count: one array), writing each observation straight into the env's row of the
caller's block. What stays in Python per env is the commit of what the simulation holds
as Python state (:meth:`~srb_env.envs.compiled_step.CompiledEnvStep.finish`, the same
call as the per-env path's) and what is rare: a due push is started (its direction drawn
from the env's generator) before the call, the full info is built at an episode's end,
and the errors are raised as the per-env path raises them.

An env takes the block exactly when :func:`~srb_env.envs.compiled_step.
unsupported_reason` is None for it (and its records have the block's types, which envs
made alike have); the others are left to the caller's per-env step
(:attr:`BlockStep.outside` says why for each). The trajectories are the per-env path's,
hence ``SRBTrackEnv.step``'s, bit for bit (tests/test_block_step.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numba
import numpy as np
from numba import njit
from numba.typed import List

from srb_env.compiled import specialise
from srb_env.envs.compiled_step import OK, EnvSlot, EnvStepInput, env_step, unsupported_reason
from srb_env.sim.policy_step import PushInput
from srb_env.task.action import ACTION_DIM

if TYPE_CHECKING:
    from srb_env.envs.srb_track import SRBTrackEnv

#: Columns of the block's per-step scalars: tau (s), the push's QP steps left, the heading
#: command (rad, NaN for none), policy steps since the reset, the next step a push may
#: start at (inf: none).
TAU, PUSH_STEPS_LEFT, HEADING, STEPS, NEXT_PUSH = range(5)
CLOCK_FIELDS = 5
#: Columns of the block's results: :func:`~srb_env.envs.compiled_step.env_step`'s tuple.
RESULT_FIELDS = 12


@njit(cache=True)
def block_step(
    slots: Any, members: np.ndarray, actions: np.ndarray, clock: np.ndarray, results: np.ndarray
) -> int:
    """:func:`env_step` for each env ``members[k]`` in turn (``slots[k]`` its records),
    stopping after the first that does not return ``OK``.

    Args:
        slots: typed list of :class:`EnvSlot`, one per member.
        members: (K,) int64, the members' rows in ``actions``, ``clock``, ``results``.
        actions: (N, ACTION_DIM) the raw actions (float32 or float64).
        clock: (N, CLOCK_FIELDS) the per-step scalars, advanced in place.
        results: (N, RESULT_FIELDS) ``env_step``'s tuple per member, written.

    Returns:
        The position in ``members`` of the env that stopped the loop, or -1.
    """
    for k in range(members.shape[0]):
        i, slot = members[k], slots[k]
        action = np.empty(ACTION_DIM)
        for j in range(ACTION_DIM):
            action[j] = actions[i, j]
        push = PushInput(slot.push_force_n, slot.push_point_body_m, int(clock[i, PUSH_STEPS_LEFT]))
        inputs = EnvStepInput(action, clock[i, TAU], slot.anchor, clock[i, HEADING], push)
        done = env_step(slot.constants, slot.state, slot.buffers, inputs, slot.out)
        row = results[i]
        row[0], row[1], row[2], row[3] = done[0], done[1], done[2], done[3]
        row[4], row[5], row[6], row[7] = done[4], done[5], done[6], done[7]
        row[8], row[9], row[10], row[11] = done[8], done[9], done[10], done[11]
        clock[i, TAU], clock[i, PUSH_STEPS_LEFT] = done[1], done[2]
        clock[i, STEPS] += 1
        if done[0] != OK:
            return k
    return -1


@njit(cache=True)
def _slot_list(slot: EnvSlot, n: int) -> Any:
    """A typed list of ``n`` copies of ``slot`` (each replaced by :func:`_put_slot`)."""
    slots = List()
    for _ in range(n):
        slots.append(slot)
    return slots


@njit(cache=True)
def _put_slot(slots: Any, k: int, slot: EnvSlot) -> None:
    slots[k] = slot


class BlockStep:
    """:func:`block_step` bound to a worker's envs and their observation rows.

    Args:
        envs: the envs (``SRBTrackEnv``, unwrapped; None: an env the caller steps).
        observations: (len(envs), OBS_DIM) float32, C-contiguous: env i's observation is
            written to row i (a vector env's shared block).

    Call :meth:`invalidate` after anything but :meth:`step` touched an env (a reset, a
    setting, a command): the block re-reads it before the next step.
    """

    def __init__(self, envs: Sequence[SRBTrackEnv | None], observations: np.ndarray):
        n = len(envs)
        self._envs = list(envs)
        self._rows = observations
        self._tracking = np.zeros((n, 3))
        self._clock = np.zeros((n, CLOCK_FIELDS))
        self._results = np.zeros((n, RESULT_FIELDS))
        self._stale = set(range(n))
        self._compiled: list[Any] = [None] * n
        #: Env index -> why it is not in the block (steps through the caller's path).
        self.outside: dict[int, str] = {i: "not reset yet" for i in range(n)}
        self._members = np.zeros(0, np.int64)
        self._slot_of: dict[int, EnvSlot] = {}  # member -> its slot
        self._position: dict[int, int] = {}  # member -> its index in the typed list
        self._slots: Any = None
        self._slot_type: Any = None
        self._kernels: tuple[Any, Any, Any] | None = None

    def invalidate(self, index: int | None = None) -> None:
        """Env ``index`` (None: every env) changed outside :meth:`step`."""
        self._stale.update(range(len(self._envs)) if index is None else (index,))

    def step(
        self, actions: np.ndarray, full_info: bool = False
    ) -> dict[int, tuple[float, bool, bool, dict | None]]:
        """Step every env in the block on its row of ``actions`` ((N, ACTION_DIM)).

        Returns:
            {env index: (reward, terminated, truncated, info)} for the envs stepped: the
            info is ``step``'s full info when ``full_info`` or at an episode's end, else
            None (its ``qp_fallback`` is :meth:`qp_fallback`). The envs of
            :attr:`outside` are not stepped.

        Raises:
            As ``SRBTrackEnv.step``, for the first env that fails (the envs before it
            were stepped, the ones after it not, as a loop over ``step`` leaves them).
        """
        if self._stale:
            self._refresh()
        members, clock = self._members, self._clock
        for k in np.flatnonzero(clock[members, STEPS] >= clock[members, NEXT_PUSH]):
            self._start_push(members[k], actions[members[k]])
        stopped = -1
        if members.shape[0]:
            stopped = self._kernels[0](self._slots, members, actions, clock, self._results)
        last = members.shape[0] if stopped < 0 else stopped + 1
        out = {}
        for i in members[:last].tolist():
            compiled = self._compiled[i]
            done = self._results[i].tolist()
            reward, terminated, truncated = compiled.finish(
                done, actions[i], self._tracking[i].copy()
            )
            info = None
            if full_info or terminated or truncated:
                info = self._envs[i].info_after_compiled_step()
            if terminated or truncated:
                self._stale.add(i)  # the caller resets it
            out[i] = (reward, terminated, truncated, info)
        return out

    def qp_fallback(self, index: int) -> bool:
        """Whether a QP step of env ``index``'s last step fell back."""
        return bool(self._results[index, 7])

    def _start_push(self, index: int, action: np.ndarray) -> None:
        """Env ``index``'s due push started (as its per-env step starts it), its records
        re-read, and its next due step set past the step about to be taken."""
        compiled = self._compiled[index]
        compiled.start_push(action)
        self._put(index)
        steps = int(self._clock[index, STEPS])
        self._clock[index, NEXT_PUSH] = compiled.next_push_step(steps + 1)

    def _refresh(self) -> None:
        """Re-read the stale envs: membership, records and scalars."""
        stale, self._stale = sorted(self._stale), set()
        for i in stale:
            env = self._envs[i]
            if env is None:
                self._leave(i, "not an SRBTrackEnv stepped through step_into")
                continue
            reason = unsupported_reason(env)
            if reason is None:
                self._compiled[i] = env.compiled_step()
                self._put(i)
            else:
                self._leave(i, reason)

    def _put(self, index: int) -> None:
        """Env ``index``'s records and scalars into the block (joining it if new)."""
        compiled = self._compiled[index]
        sim = self._envs[index].simulation
        slot = compiled.slot(self._rows[index], self._tracking[index])
        clock = self._clock[index]
        clock[TAU] = sim.reference_time_s
        clock[PUSH_STEPS_LEFT] = sim.push_input().steps_left
        clock[HEADING] = compiled.heading_command_rad()
        clock[STEPS] = sim.steps
        clock[NEXT_PUSH] = compiled.next_push_step()
        if index in self._slot_of:
            try:  # (a mismatched record type is refused as the slot is unboxed)
                self._kernels[2](self._slots, self._position[index], slot)
            except TypeError:
                self._leave(index, "its records' types differ from the block's")
                return
            self._slot_of[index] = slot
            return
        if self._kernels is None:
            self._slot_type, self._kernels = numba.typeof(slot), _bind(slot)
        elif numba.typeof(slot) != self._slot_type:
            self._leave(index, "its records' types differ from the block's")
            return
        self.outside.pop(index, None)
        self._slot_of[index] = slot
        self._rebuild()

    def _leave(self, index: int, reason: str) -> None:
        """Env ``index`` out of the block (stepped by the caller), for ``reason``."""
        self.outside[index] = reason
        if self._slot_of.pop(index, None) is not None:
            self._rebuild()

    def _rebuild(self) -> None:
        """The typed list of the members' slots, after the membership changed."""
        members = sorted(self._slot_of)
        self._members = np.array(members, np.int64)
        self._position = {i: k for k, i in enumerate(members)}
        self._slots = None
        if members:
            self._slots = self._kernels[1](self._slot_of[members[0]], len(members))
            for k, i in enumerate(members):
                self._kernels[2](self._slots, k, self._slot_of[i])


def _bind(slot: EnvSlot) -> tuple[Any, Any, Any]:
    """The block's kernels (step, new slot list, replace a slot) bound to ``slot``'s types."""
    new_list = specialise(_slot_list, slot, 1)
    slots = new_list(slot, 1)
    step = specialise(
        block_step,
        slots,
        np.zeros(1, np.int64),
        np.zeros((1, ACTION_DIM), np.float32),
        np.zeros((1, CLOCK_FIELDS)),
        np.zeros((1, RESULT_FIELDS)),
    )
    return step, new_list, specialise(_put_slot, slots, 0, slot)
