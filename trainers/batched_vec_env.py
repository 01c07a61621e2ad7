"""A vector env with few worker processes, each stepping several envs in turn.

``SubprocVecEnv`` runs one process per env: with many envs on few cores the pipes
and context switches cost more than a fast env's step. Here each of ``n_workers``
processes owns a ``DummyVecEnv`` of its share of the envs, so one round trip per
worker carries a batch. With ``in_process`` (as srb-train runs it) the first block is
stepped in the calling process while the workers step theirs: on a machine with as many
blocks as cores the caller would otherwise only wait, and waking a sleeping worker costs
about as much as stepping a few envs (docs/benchmarks.md). The env-facing behaviour
(auto-reset, ``terminal_observation``, ``TimeLimit.truncated``, seeding) is
``DummyVecEnv``'s. ``benchmarks/vec_env_throughput.py``
and ``benchmarks/env_throughput.py`` measure the difference.

What crosses the process boundary each step is kept small:

- actions, observations, rewards and done flags live in one shared-memory block
  (:class:`SharedStepBuffers`): the main process writes the actions and the workers
  write their results in place, so a step message carries no arrays, and only the infos
  are pickled;
- ``DummyVecEnv.step_wait`` deep-copies every env's info each step, which the worker does
  not need (each ``env.step`` returns a new dict, pickled to the main process anyway);
- with ``info_keys`` only the keys the consumer reads cross the pipe (for PPO:
  :data:`SB3_INFO_KEYS`). An SRBTrack info holds ~10 small arrays: deep-copying and
  pickling them cost more than the env's step.

An env with a ``step_into(action, observation_out, full_info)`` method (``SRBTrackEnv``
with ``qp_solver="box"``: the whole step one compiled call, :mod:`srb_env.envs.compiled_step`),
alone or under SB3's ``Monitor``, writes its observation straight into its shared row,
and when ``info_keys`` are among :data:`CHEAP_INFO_KEYS` its info is built in full only at
an episode's end (the other steps carry ``qp_fallback`` alone). A worker steps all such
envs with one compiled call per vector step (:class:`srb_env.envs.block_step.BlockStep`,
which writes their rewards and done flags too; ``Monitor``'s bookkeeping is done here,
its episode record by ``Monitor`` itself); the envs the block leaves out (its
``outside`` names why: ``unsupported_reason``) take ``step_into``. Before any command
but a step reaches the envs, the block commits its state to them. Other wrappers keep
the plain ``step``.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
from collections.abc import Callable, Sequence
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

#: The info keys Stable-Baselines3's on-policy algorithms read (Monitor's episode record,
#: success flag, and the auto-reset's terminal observation and truncation flag).
SB3_INFO_KEYS = ("episode", "is_success", "terminal_observation", "TimeLimit.truncated")

#: The info keys a ``step_into`` env gives without building its full info: SB3's (the
#: auto-reset's and Monitor's, or at an episode's end) and the QP's fallback flag.
CHEAP_INFO_KEYS = frozenset((*SB3_INFO_KEYS, "qp_fallback"))

#: Byte alignment of each array in the shared block.
_ALIGN = 64
#: Seconds a worker gets to close its envs before it is terminated.
_JOIN_TIMEOUT_S = 10.0


class SharedStepBuffers:
    """The per-step arrays of ``n_envs`` envs in one shared-memory block.

    ``actions`` (n_envs, *action shape), ``observations`` (n_envs, *observation shape),
    ``rewards`` (n_envs,) float32 and ``dones`` (n_envs,) bool, with the spaces' dtypes
    (rewards and dones as ``DummyVecEnv`` keeps them). The main process creates the block
    (``name=None``) and unlinks it in :meth:`close`; a worker attaches by name.
    """

    def __init__(
        self,
        n_envs: int,
        observation_space: gym.Space,
        action_space: gym.Space,
        name: str | None = None,
    ):
        specs = {
            "actions": ((n_envs, *action_space.shape), action_space.dtype),
            "observations": ((n_envs, *observation_space.shape), observation_space.dtype),
            "rewards": ((n_envs,), np.dtype(np.float32)),
            "dones": ((n_envs,), np.dtype(bool)),
        }
        offsets, size = {}, 0
        for key, (shape, dtype) in specs.items():
            offsets[key] = size
            size += -(-int(np.prod(shape)) * np.dtype(dtype).itemsize // _ALIGN) * _ALIGN
        self.owner = name is None
        self.shm = SharedMemory(create=True, size=size) if self.owner else SharedMemory(name)
        self.arrays = {
            key: np.ndarray(shape, dtype, buffer=self.shm.buf, offset=offsets[key])
            for key, (shape, dtype) in specs.items()
        }

    def close(self) -> None:
        """Release the views and the mapping; the creator also unlinks the block."""
        self.arrays = {}
        self.shm.close()
        if self.owner:
            self.shm.unlink()


def _check_space(space: gym.Space, what: str) -> None:
    if space.shape is None or isinstance(space, gym.spaces.Dict | gym.spaces.Tuple):
        raise ValueError(
            f"BatchedSubprocVecEnv needs array {what} spaces (Box, Discrete, MultiDiscrete, "
            f"MultiBinary), got {space}"
        )


class _IntoRow(gym.Wrapper):
    """``step`` through the env's ``step_into``: the observation into ``row`` (a view of
    the env's shared row, returned as the observation), the full info only when
    ``full_info`` or at an episode's end. :meth:`replay` hands a step the block took to
    the wrappers outside (SB3's ``Monitor`` at an episode's end)."""

    def __init__(self, env: gym.Env, row: np.ndarray, full_info: bool):
        super().__init__(env)
        self.row, self.full_info = row, full_info
        self._taken: tuple[float, bool, bool, dict] | None = None

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._taken is not None:
            (reward, terminated, truncated, info), self._taken = self._taken, None
        else:
            step = self.env.step_into(action, self.row, self.full_info)
            reward, terminated, truncated, info = step
        return self.row, reward, terminated, truncated, info

    def replay(self, outer: gym.Env, action: np.ndarray, taken: tuple) -> tuple:
        """``outer.step(action)`` (a wrapper of this one) returning ``taken``, the
        (reward, terminated, truncated, info) of a step already taken."""
        self._taken = taken
        return outer.step(action)


def _steps_into(env: gym.Env) -> bool:
    """Whether ``env`` has ``step_into`` and a compiled step (the box QP path)."""
    config = getattr(env, "sim_config", None)
    return hasattr(env, "step_into") and getattr(config, "qp_solver", None) == "box"


class _WorkerVecEnv(DummyVecEnv):
    """A worker's envs: ``DummyVecEnv`` stepping from and into shared arrays, returning
    only its infos, without a deep copy, optionally reduced to ``info_keys``; its box
    envs stepped as one block (:class:`srb_env.envs.block_step.BlockStep`)."""

    def __init__(self, env_fns: list[Callable[[], gym.Env]], info_keys: tuple[str, ...] | None):
        super().__init__(env_fns)
        self.info_keys = info_keys
        self.shared: SharedStepBuffers | None = None
        self.owns_shared = False
        self.rows = slice(0, self.num_envs)
        self.block: Any = None
        self._into: list[_IntoRow | None] = [None] * self.num_envs

    def attach(self, block: str | SharedStepBuffers, n_envs: int, rows: slice) -> None:
        """Step from and into rows ``rows`` of the shared block: its name (a worker
        process maps it, and unmaps it at close) or the main process's own buffers (an
        in-process block; their owner closes them)."""
        self.owns_shared = isinstance(block, str)
        if self.owns_shared:
            block = SharedStepBuffers(n_envs, self.observation_space, self.action_space, block)
        self.shared = block
        self.rows = rows
        arrays = self.shared.arrays
        # DummyVecEnv's own buffers become the shared rows: _save_obs writes in place.
        self.buf_obs[None] = arrays["observations"][rows]
        self.buf_rews = arrays["rewards"][rows]
        self.buf_dones = arrays["dones"][rows]
        self.full_info = self.info_keys is None or not CHEAP_INFO_KEYS.issuperset(self.info_keys)
        for i, env in enumerate(self.envs):  # alone or under one Monitor
            row = self.buf_obs[None][i]
            if type(env) is Monitor and _steps_into(env.env):
                env.env = self._into[i] = _IntoRow(env.env, row, self.full_info)
            elif _steps_into(env):
                self.envs[i] = self._into[i] = _IntoRow(env, row, self.full_info)
        if any(self._into):
            from srb_env.envs.block_step import BlockStep

            envs = [None if into is None else into.env for into in self._into]
            self.block = BlockStep(envs, self.buf_obs[None], self.buf_rews, self.buf_dones)

    def touched(self) -> None:
        """Something but a step is about to reach the envs (a reset, a setting, a method,
        an attribute read): the block commits its state to them and re-reads them before
        its next step."""
        if self.block is not None:
            self.block.flush()
            self.block.invalidate()

    def step_shared(self) -> tuple[list[dict], dict[int, dict]]:
        """Step every env on its shared action row; results go to the shared rows.

        Returns:
            The step infos, and the reset infos of the envs that auto-reset (by local
            index; the others' are unchanged, so they do not cross the pipe).
        """
        actions = self.shared.arrays["actions"][self.rows].copy()
        stepped = set()
        ended = {}
        if self.block is not None:
            taken = self.block.step(actions, self.full_info)
            ended = taken.ended
            stepped = self._book_block(taken)
        reset_infos = {}
        for i, env in enumerate(self.envs):
            if i in stepped:
                continue
            if i in ended:  # the block took the step: the wrappers outside see it now
                step = self._into[i].replay(env, actions[i], ended[i])
                obs, reward, terminated, truncated, info = step
            else:
                obs, reward, terminated, truncated, info = env.step(actions[i])
            self.buf_rews[i] = reward
            self.buf_dones[i] = done = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if done:
                info["terminal_observation"] = obs.copy()  # (obs may be the shared row)
                obs, reset_infos[i] = env.reset()
                self.reset_infos[i] = reset_infos[i]
                if self.block is not None:
                    self.block.invalidate(i)
            self._save_obs(i, obs)
            self.buf_infos[i] = self._kept(info)
        return self.buf_infos, reset_infos

    def _book_block(self, taken: Any) -> set[int]:
        """The infos of the block's ongoing episodes (SB3's ``Monitor`` books their
        rewards, as its ``step`` does); returns those envs. The block already wrote their
        observations, rewards and dones."""
        stepped = set()
        for i in taken.members:
            if i in taken.ended:
                continue
            env = self.envs[i]
            if env is not self._into[i]:  # a Monitor
                env.rewards.append(taken.rewards[i])
                env.total_steps += 1
            info = {"qp_fallback": taken.fallbacks[i] != 0, "TimeLimit.truncated": False}
            self.buf_infos[i] = self._kept(info)
            stepped.add(i)
        return stepped

    def _kept(self, info: dict) -> dict:
        """``info`` reduced to ``info_keys``."""
        if self.info_keys is None:
            return info
        return {k: info[k] for k in self.info_keys if k in info}

    def close(self) -> None:
        super().close()
        if self.shared is not None:
            self.buf_obs[None] = self.buf_rews = self.buf_dones = None
            if self.owns_shared:
                self.shared.close()


def _handlers(envs: _WorkerVecEnv) -> dict[str, Callable[[Any], Any]]:
    """What a worker does for each command but "close" (the reply is the return value)."""
    return {
        "step": lambda _: envs.step_shared(),
        "attach": lambda data: envs.attach(*data),
        "reset": lambda data: _reset(envs, *data),
        "get_spaces": lambda _: (envs.observation_space, envs.action_space),
        "get_attr": lambda data: envs.get_attr(data[0], data[1]),
        "set_attr": lambda data: envs.set_attr(data[0], data[1], data[2]),
        "env_method": lambda data: envs.env_method(data[0], *data[1], indices=data[3], **data[2]),
        "is_wrapped": lambda data: envs.env_is_wrapped(data[0], data[1]),
        "has_attr": lambda name: envs.has_attr(name),  # False, not an AttributeError
        "render": lambda _: envs.get_images(),
    }


def _worker(
    remote: Any,
    parent_remote: Any,
    env_fns: CloudpickleWrapper,
    info_keys: tuple[str, ...] | None,
) -> None:
    parent_remote.close()
    envs = _WorkerVecEnv(env_fns.var, info_keys)
    handlers = _handlers(envs)
    try:
        while True:
            cmd, data = remote.recv()
            if cmd == "close":
                envs.close()
                remote.close()
                return
            if cmd != "step":
                envs.touched()
            remote.send(handlers[cmd](data))
    except (EOFError, KeyboardInterrupt):
        return


class _InProcessWorker:
    """A block of envs in the main process behind a worker's pipe end: ``send`` keeps
    the command, ``recv`` runs it and returns the reply (so that a step sent to every
    worker runs here while the processes run theirs). Its envs' errors are raised
    as they are, from ``recv``."""

    #: As a process's: it never exits on its own (for the dead-worker message).
    exitcode = None

    def __init__(self, env_fns: list[Callable[[], gym.Env]], info_keys: tuple[str, ...] | None):
        self.envs = _WorkerVecEnv(env_fns, info_keys)
        self._handlers = _handlers(self.envs)
        self._sent: tuple[str, Any] | None = None

    def send(self, message: tuple[str, Any]) -> None:
        if message[0] == "close":
            self._sent = None
            self.envs.close()
        else:
            self._sent = message

    def recv(self) -> Any:
        (cmd, data), self._sent = self._sent, None
        if cmd != "step":
            self.envs.touched()
        return self._handlers[cmd](data)

    def poll(self, timeout: float = 0.0) -> bool:
        """False: no reply waits here (a command runs when it is received)."""
        return False

    def close(self) -> None:
        """Nothing to release (``send(("close", None))`` closed the envs)."""

    def join(self, timeout: float | None = None) -> None:
        """As a process's: there is no process to wait for."""

    def is_alive(self) -> bool:
        return False


def _reset(envs: DummyVecEnv, first_seed: int | None, options: list[dict]) -> list:
    """Reset the worker's envs (observations to the shared rows); seeded envs get
    ``first_seed + local index``."""
    if first_seed is not None:
        envs.seed(first_seed)
    envs.set_options(options)
    envs.reset()
    return envs.reset_infos


class BatchedSubprocVecEnv(VecEnv):
    """``len(env_fns)`` envs spread over ``n_workers`` processes (contiguous blocks).

    Args:
        env_fns: one picklable factory per env; their observation and action spaces must
            be array spaces (not ``Dict`` or ``Tuple``).
        n_workers: processes; at most one per env.
        start_method: multiprocessing start method (default: forkserver where available).
        info_keys: the step info keys to return (others are dropped in the worker), e.g.
            :data:`SB3_INFO_KEYS`; None for all.
        in_process: the first block is stepped in the calling process (while the other
            workers step theirs) instead of a process of its own: one process fewer
            to wake each step, and the caller's core works instead of waiting; the
            others' behaviour is the same (an env's error in that block is raised as it
            is, from ``step_wait``, rather than as a dead worker).

    Raises:
        ValueError: on a worker count outside [1, n_envs] or a non-array space.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int,
        start_method: str | None = None,
        info_keys: Sequence[str] | None = None,
        in_process: bool = False,
    ):
        n_envs = len(env_fns)
        if not 1 <= n_workers <= n_envs:
            raise ValueError(f"n_workers = {n_workers} must be in [1, n_envs = {n_envs}]")
        bounds = np.linspace(0, n_envs, n_workers + 1).round().astype(int)
        self.blocks = [range(a, b) for a, b in itertools.pairwise(bounds)]
        method = start_method or (
            "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        )
        ctx = mp.get_context(method)
        # One resource tracker for the shared block, started here so that forked workers
        # inherit it rather than start their own (which would unlink the block at exit).
        resource_tracker.ensure_running()
        self.remotes, self.processes = [], []
        keys = None if info_keys is None else tuple(info_keys)
        for k, block in enumerate(self.blocks):
            if in_process and k == 0:
                local = _InProcessWorker([env_fns[i] for i in block], keys)
                self.remotes.append(local)
                self.processes.append(local)
                continue
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in block])
            proc = ctx.Process(target=_worker, args=(work_remote, remote, fns, keys), daemon=True)
            proc.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(proc)
        self.closed = self.waiting = False
        self.shared: SharedStepBuffers | None = None
        #: Set when a worker is found dead: every later call raises it (the replies still
        #: in the other workers' pipes would be read as answers to the wrong request).
        self.failure: str | None = None
        try:  # a worker whose envs fail to build has died: named, the others stopped
            observation_space, action_space = self._call([(0, ("get_spaces", None))])[0]
            _check_space(observation_space, "observation")
            _check_space(action_space, "action")
            self.shared = SharedStepBuffers(n_envs, observation_space, action_space)
            self._call(
                [
                    (worker, ("attach", (self._block_for(worker), n_envs, slice(*bounds))))
                    for worker, bounds in enumerate((b.start, b.stop) for b in self.blocks)
                ]
            )
        except (ValueError, RuntimeError):
            self.close()
            raise
        super().__init__(n_envs, observation_space, action_space)

    def _block_for(self, worker: int) -> str | SharedStepBuffers:
        """What ``worker`` attaches to: the shared block's name, or for the in-process
        block the buffers themselves."""
        if isinstance(self.remotes[worker], _InProcessWorker):
            return self.shared
        return self.shared.shm.name

    def _by_worker(self, indices: Any) -> list[tuple[int, list[int]]]:
        """(worker, local indices) for each worker holding some of ``indices``."""
        wanted = set(self._get_indices(indices))
        out = []
        for worker, block in enumerate(self.blocks):
            local = [i - block.start for i in block if i in wanted]
            if local:
                out.append((worker, local))
        return out

    def _call(self, requests: list[tuple[int, tuple[str, Any]]]) -> list[Any]:
        """Send each (worker, message), then gather the replies in the same order."""
        for worker, message in requests:
            self._send(worker, message)
        return [self._receive(worker) for worker, _ in requests]

    def step_async(self, actions: np.ndarray) -> None:
        self.shared.arrays["actions"][:] = actions
        self.waiting = True  # before the sends: close() drains the workers that got one
        for worker in range(len(self.blocks)):
            self._send(worker, ("step", None))

    def step_wait(self) -> Any:
        infos = []
        for worker, block in enumerate(self.blocks):
            step_infos, reset_infos = self._receive(worker)
            infos += step_infos
            for i, reset_info in reset_infos.items():  # as SubprocVecEnv keeps them
                self.reset_infos[block.start + i] = reset_info
        self.waiting = False
        arrays = self.shared.arrays
        return (
            arrays["observations"].copy(),
            arrays["rewards"].copy(),
            arrays["dones"].copy(),
            infos,
        )

    def _send(self, worker: int, message: tuple[str, Any]) -> None:
        """Send to one worker; if it (or any worker before) died, an error naming it."""
        if self.failure is not None:
            raise RuntimeError(self.failure)
        try:
            self.remotes[worker].send(message)
        except OSError as err:  # BrokenPipeError, ConnectionResetError
            raise self._dead_worker(worker) from err

    def _receive(self, worker: int) -> Any:
        """The reply of one worker; if it (or any worker before) died, an error naming it."""
        if self.failure is not None:
            raise RuntimeError(self.failure)
        try:
            return self.remotes[worker].recv()
        except (EOFError, OSError) as err:
            raise self._dead_worker(worker) from err
        except Exception as err:  # an env of the in-process block: raised as it is
            block = self.blocks[worker]
            self.failure = (
                f"BatchedSubprocVecEnv's in-process block (envs {block.start}-{block.stop - 1}) "
                f"raised {type(err).__name__}: {err}; close this vector env"
            )
            raise

    def _dead_worker(self, worker: int) -> RuntimeError:
        proc, block = self.processes[worker], self.blocks[worker]
        proc.join(_JOIN_TIMEOUT_S)
        self.failure = (
            f"BatchedSubprocVecEnv worker {worker} (envs {block.start}-{block.stop - 1}) "
            f"exited with code {proc.exitcode}; its traceback, if any, is on stderr above; "
            "close this vector env"
        )
        return RuntimeError(self.failure)

    def reset(self) -> np.ndarray:
        # VecEnv.seed(s) gives env i the seed s + i: contiguous within a block.
        replies = self._call(
            [
                (
                    worker,
                    ("reset", (self._seeds[block.start], self._options[block.start : block.stop])),
                )
                for worker, block in enumerate(self.blocks)
            ]
        )
        self.reset_infos = [info for infos in replies for info in infos]
        self._reset_seeds()
        self._reset_options()
        return self.shared.arrays["observations"].copy()

    def _stop_workers(self) -> None:
        """Drain a step in flight, ask each worker to close, join it and close the parent's
        pipe ends; a worker that died (its env raised, or it was killed) or does not
        answer or stop within ``_JOIN_TIMEOUT_S`` is terminated."""
        for remote in self.remotes:
            try:
                if self.waiting and remote.poll(_JOIN_TIMEOUT_S):
                    remote.recv()  # the step's reply: the worker reads "close" next
                remote.send(("close", None))
            except (EOFError, OSError):  # the worker is gone
                pass
        self.waiting = False
        for proc in self.processes:
            proc.join(_JOIN_TIMEOUT_S)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        for remote in self.remotes:
            remote.close()
        self.closed = True

    def close(self) -> None:
        if self.closed:
            return
        try:
            self._stop_workers()
        finally:
            if self.shared is not None:
                self.shared.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        replies = self._call([(worker, ("render", None)) for worker in range(len(self.blocks))])
        return [image for images in replies for image in images]

    def has_attr(self, attr_name: str) -> bool:
        """Whether every env has ``attr_name`` (asked in the workers, as SubprocVecEnv does:
        the base class's ``get_attr`` would raise AttributeError in a worker)."""
        requests = [(worker, ("has_attr", attr_name)) for worker in range(len(self.blocks))]
        return all(self._call(requests))

    def _per_worker(self, cmd: str, indices: Any, *data: Any) -> list[Any]:
        """``cmd`` with ``(*data, local indices)`` on each worker holding ``indices``;
        the workers' result lists joined in env order."""
        requests = [(worker, (cmd, (*data, local))) for worker, local in self._by_worker(indices)]
        return [value for values in self._call(requests) for value in values]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return self._per_worker("get_attr", indices, attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        requests = [
            (worker, ("set_attr", (attr_name, value, local)))
            for worker, local in self._by_worker(indices)
        ]
        self._call(requests)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        return self._per_worker("env_method", indices, method_name, method_args, method_kwargs)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        return self._per_worker("is_wrapped", indices, wrapper_class)
