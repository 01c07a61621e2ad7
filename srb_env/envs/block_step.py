"""A block of box-path envs stepped in one compiled call: a vector env worker's envs.

:meth:`SRBTrackEnv.step_into` is one compiled call per env (:mod:`srb_env.envs.
compiled_step`), with about 15 us of Python around it in a vector env's worker (the
wrappers, the checks, the inputs' records, the commit of the simulation's state; the
kernel itself takes about 28 us). :class:`BlockStep` steps all of a worker's envs with one
call of :func:`block_step`, which loops :func:`~srb_env.envs.compiled_step.env_step` over
the envs' records (:class:`~srb_env.envs.compiled_step.EnvSlot`, held in a numba typed
list, so a call unboxes one object, not each env's 40 arrays) and their per-step scalars
(tau, the push's steps left, the heading command, the step counts: one array), writing
observations, rewards and done flags straight into the caller's rows. Python is left for
what must be Python: a due push is started (its direction drawn from the env's generator)
before the call, and at an episode's end the env's state is committed to its simulation
(:meth:`~srb_env.envs.compiled_step.CompiledEnvStep.finish`, the per-env path's own
commit) and the full info built; otherwise the simulations' Python state is committed
only when something reads it (:meth:`BlockStep.flush`). Errors are raised as the per-env
path raises them.

An env takes the block exactly when :func:`~srb_env.envs.compiled_step.
unsupported_reason` is None for it (and its records have the block's types, which envs
made alike have); the others are left to the caller's per-env step
(:attr:`BlockStep.outside` says why for each). The trajectories are the per-env path's,
hence ``SRBTrackEnv.step``'s, bit for bit (tests/test_block_step.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numba
import numpy as np
from numba import njit
from numba.typed import List

from srb_env.compiled import specialise
from srb_env.envs.compiled_step import (
    BAD_ACTION,
    BAD_QP_INPUT,
    BAD_RATE,
    OK,
    EnvSlot,
    EnvStepInput,
    env_step,
    unsupported_reason,
)
from srb_env.sim.policy_step import PushInput
from srb_env.task.action import ACTION_DIM
from srb_env.task.observation import OBS_DIM

if TYPE_CHECKING:
    from srb_env.envs.srb_track import SRBTrackEnv

#: Columns of the block's per-step scalars: tau (s), the push's QP steps left, the heading
#: command (rad, NaN for none), policy steps since the reset, the episode's length in
#: policy steps, the next step a push may start at (inf: none).
TAU, PUSH_STEPS_LEFT, HEADING, STEPS, EPISODE_STEPS, NEXT_PUSH = range(6)
CLOCK_FIELDS = 6
#: Columns of the block's results: :func:`~srb_env.envs.compiled_step.env_step`'s tuple
#: (the reward at ``REWARD``, the QP's fallback flag at ``FALLBACK``), then the
#: terminated and truncated flags.
FALLBACK, REWARD, TERMINATED, TRUNCATED = 7, 10, 12, 13
RESULT_FIELDS = 14
#: :func:`block_step`'s stop code (besides ``env_step``'s status codes) for an env whose
#: scheduled push may start now: the caller starts it, then calls again from that env.
PUSH_DUE = -1


class BlockOutputs(NamedTuple):
    """Where :func:`block_step` writes, one row per env.

    Attributes:
        observations: (N, OBS_DIM) float32.
        rewards: (N,) float32 (as a vector env keeps them).
        dones: (N,) bool, terminated or truncated.
        results: (N, RESULT_FIELDS) float64, of each env's last step that changed it.
        advanced: (N,) bool, set for each env whose state a step changed.
        stop: (2,) why the call stopped before its last env (``OK``: it did not):
            ``PUSH_DUE`` (that env was not stepped), or the status code and phase rate of
            ``env_step`` for that env.
    """

    observations: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    results: np.ndarray
    advanced: np.ndarray
    stop: np.ndarray


@njit(cache=True)
def block_step(
    slots: Any,
    members: np.ndarray,
    actions: np.ndarray,
    clock: np.ndarray,
    out: BlockOutputs,
    start: int,
) -> int:
    """:func:`env_step` for each env ``members[k]``, k from ``start`` on, in turn
    (``slots[k]`` its records; the observation goes where its slot says, a row of
    ``out.observations``), stopping before an env whose push is due and after one whose
    step does not return ``OK`` (``out.stop`` says which).

    Args:
        slots: typed list of :class:`EnvSlot`, one per member.
        members: (K,) int64, the members' rows in ``actions``, ``clock`` and ``out``.
        actions: (N, ACTION_DIM) the raw actions (float32).
        clock: (N, CLOCK_FIELDS) the per-step scalars, advanced in place.
        out: rewards, dones and results written.
        start: the first position in ``members`` to step.

    Returns:
        The position in ``members`` of the env that stopped the loop, or -1.
    """
    out.stop[0] = OK
    for k in range(start, members.shape[0]):
        i, slot = members[k], slots[k]
        if clock[i, STEPS] >= clock[i, NEXT_PUSH]:
            out.stop[0] = PUSH_DUE
            return k
        action = np.empty(ACTION_DIM)
        for j in range(ACTION_DIM):
            action[j] = actions[i, j]
        push = PushInput(slot.push_force_n, slot.push_point_body_m, int(clock[i, PUSH_STEPS_LEFT]))
        inputs = EnvStepInput(action, clock[i, TAU], slot.anchor, clock[i, HEADING], push)
        done = env_step(slot.constants, slot.state, slot.buffers, inputs, slot.out)
        code = done[0]
        if code == BAD_ACTION or code == BAD_RATE:
            out.stop[0], out.stop[1] = code, done[9]
            return k
        row = out.results[i]
        row[0], row[1], row[2], row[3] = done[0], done[1], done[2], done[3]
        row[4], row[5], row[6], row[7] = done[4], done[5], done[6], done[7]
        row[8], row[9], row[10], row[11] = done[8], done[9], done[10], done[11]
        if code == BAD_QP_INPUT:
            out.stop[0] = code
            return k
        clock[i, TAU], clock[i, PUSH_STEPS_LEFT] = done[1], done[2]
        clock[i, STEPS] += 1
        out.advanced[i] = True
        terminated = done[11] != 0
        truncated = not terminated and clock[i, STEPS] >= clock[i, EPISODE_STEPS]
        row[TERMINATED], row[TRUNCATED] = terminated, truncated
        out.rewards[i] = done[10]
        out.dones[i] = terminated or truncated
        if code != OK:
            out.stop[0] = code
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


class BlockTaken(NamedTuple):
    """What one :meth:`BlockStep.step` did.

    Attributes:
        members: the env indices stepped (the others are :attr:`BlockStep.outside`).
        rewards: by env index, the members' rewards (float64, as ``step`` returns them).
        fallbacks: by env index, whether a QP step of the member's fell back
            (``info["qp_fallback"]``; nonzero: it did).
        ended: {env index: (reward, terminated, truncated, full info)} of the envs whose
            episode ended (all members with ``full_info``: every step's info).
    """

    members: list[int]
    rewards: list[float]
    fallbacks: list[float]
    ended: dict[int, tuple[float, bool, bool, dict]]


class BlockStep:
    """:func:`block_step` bound to a worker's envs and the arrays it writes.

    The block keeps the members' per-step scalars and last results itself and commits
    them to the envs' simulations (:meth:`flush`) only when something reads them: at an
    episode's end, before an error is raised, and when the caller calls :meth:`flush`,
    which it must before anything but :meth:`step` reads or changes an env (a reset, a
    setting, a snapshot); then :meth:`invalidate`, and the block re-reads the env.

    Args:
        envs: the envs (``SRBTrackEnv``, unwrapped; None: an env the caller steps).
        observations, rewards, dones: where the block writes, row i for env i, as
            :class:`BlockOutputs` (a vector env's shared rows).
    """

    def __init__(
        self,
        envs: Sequence[SRBTrackEnv | None],
        observations: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
    ):
        n = len(envs)
        self._envs = list(envs)
        self._dirty = np.zeros(n, bool)  # stepped since the last commit
        results = np.zeros((n, RESULT_FIELDS))
        self._out = BlockOutputs(observations, rewards, dones, results, self._dirty, np.zeros(2))
        self._tracking = np.zeros((n, 3))
        self._clock = np.zeros((n, CLOCK_FIELDS))
        self._stale = set(range(n))
        self._compiled: list[Any] = [None] * n
        #: Env index -> why it is not in the block (steps through the caller's path).
        self.outside: dict[int, str] = {i: "not reset yet" for i in range(n)}
        self._members = np.zeros(0, np.int64)
        self._member_list: list[int] = []
        self._slot_of: dict[int, EnvSlot] = {}  # member -> its slot
        self._position: dict[int, int] = {}  # member -> its index in the typed list
        self._slots: Any = None
        self._slot_type: Any = None
        self._kernels: tuple[Any, Any, Any] | None = None

    def invalidate(self, index: int | None = None) -> None:
        """Env ``index`` (None: every env) changed outside :meth:`step` (after
        :meth:`flush`): re-read before the next step."""
        self._stale.update(range(len(self._envs)) if index is None else (index,))

    def flush(self) -> None:
        """Commit every member's state to its simulation."""
        for i in np.flatnonzero(self._dirty).tolist():
            self._commit(i)

    def step(self, actions: np.ndarray, full_info: bool = False) -> BlockTaken:
        """Step every env in the block on its row of ``actions`` ((N, ACTION_DIM)
        float32): observations, rewards and dones written to the outputs' rows.

        Raises:
            As ``SRBTrackEnv.step``, for the first env that fails (the envs before it
            were stepped, the ones after it not, as a loop over ``step`` leaves them).
        """
        if self._stale:
            self._refresh()
        members = self._members
        stopped = 0
        while members.shape[0] and stopped >= 0:  # (no members: no kernels bound yet)
            stopped = self._kernels[0](
                self._slots, members, actions, self._clock, self._out, stopped
            )
            if stopped >= 0:
                self._handle_stop(int(members[stopped]), actions)
        results = self._out.results
        ended = {}
        if full_info or self._out.dones[members].any():
            for i in np.flatnonzero(self._out.dones[members] | full_info).tolist():
                index = int(members[i])
                self._commit(index)
                terminated, truncated = results[index, TERMINATED:].tolist()
                info = self._envs[index].info_after_compiled_step()
                ended[index] = (results[index, REWARD], bool(terminated), bool(truncated), info)
        return BlockTaken(
            self._member_list,
            results[:, REWARD].tolist(),
            results[:, FALLBACK].tolist(),
            ended,
        )

    def _handle_stop(self, index: int, actions: np.ndarray) -> None:
        """Why the call stopped at env ``index``: its due push is started (the call goes
        on from it), or its error raised."""
        if self._out.stop[0] == PUSH_DUE:
            if not np.isfinite(actions[index]).all():
                self.flush()  # the envs before it stepped; start_push raises, naming it
            self._start_push(index, actions[index])
            return
        self._raise(index, actions)

    def _raise(self, index: int, actions: np.ndarray) -> None:
        """The error of env ``index``'s step, which stopped the block: the other members
        committed first. A refused step leaves its env as it was; after a non-finite QP
        input or observation the env needs a reset, as after the per-env path's."""
        code, rate = self._out.stop.tolist()
        if code in (BAD_ACTION, BAD_RATE):
            self.flush()
            self._compiled[index].raise_refused(int(code), actions[index], rate)
        self._dirty[index] = False
        self.flush()
        self._commit(index)  # raises (a non-finite QP input or observation)
        raise RuntimeError(f"block_step stopped at env {index} without an error")  # unreachable

    def _commit(self, index: int) -> None:
        """Env ``index``'s last step committed (:meth:`CompiledEnvStep.finish`)."""
        self._dirty[index] = False
        done = self._out.results[index].tolist()
        self._compiled[index].finish(
            done, self._tracking[index].copy(), int(self._clock[index, STEPS])
        )

    def _start_push(self, index: int, action: np.ndarray) -> None:
        """Env ``index``'s due push started (as its per-env step starts it, from its
        committed state), its records re-read, and its next due step set past the step
        about to be taken."""
        if self._dirty[index]:
            self._commit(index)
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
        slot = compiled.slot(self._out.observations[index], self._tracking[index])
        clock = self._clock[index]
        clock[TAU] = sim.reference_time_s
        clock[PUSH_STEPS_LEFT] = sim.push_input().steps_left
        clock[HEADING] = compiled.heading_command_rad()
        clock[STEPS] = sim.steps
        clock[EPISODE_STEPS] = self._envs[index].task.episode_steps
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
        self._members, self._member_list = np.array(members, np.int64), members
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
    outputs = BlockOutputs(
        np.zeros((1, OBS_DIM), np.float32),
        np.zeros(1, np.float32),
        np.zeros(1, bool),
        np.zeros((1, RESULT_FIELDS)),
        np.zeros(1, bool),
        np.zeros(2),
    )
    step = specialise(
        block_step,
        slots,
        np.zeros(1, np.int64),
        np.zeros((1, ACTION_DIM), np.float32),
        np.zeros((1, CLOCK_FIELDS)),
        outputs,
        0,
    )
    return step, new_list, specialise(_put_slot, slots, 0, slot)
