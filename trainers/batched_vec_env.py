"""A vector env with few worker processes, each stepping several envs in turn.

``SubprocVecEnv`` runs one process per env: with many envs on few cores the pipes
and context switches cost more than a fast env's step. Here each of ``n_workers``
processes owns a ``DummyVecEnv`` of its share of the envs, so one round trip per
worker carries a batch. The env-facing behaviour (auto-reset, ``terminal_observation``,
``TimeLimit.truncated``, seeding) is ``DummyVecEnv``'s. ``benchmarks/vec_env_throughput.py``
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
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper

#: The info keys Stable-Baselines3's on-policy algorithms read (Monitor's episode record,
#: success flag, and the auto-reset's terminal observation and truncation flag).
SB3_INFO_KEYS = ("episode", "is_success", "terminal_observation", "TimeLimit.truncated")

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


class _WorkerVecEnv(DummyVecEnv):
    """A worker's envs: ``DummyVecEnv`` stepping from and into shared arrays, returning
    only its infos, without a deep copy, optionally reduced to ``info_keys``."""

    def __init__(self, env_fns: list[Callable[[], gym.Env]], info_keys: tuple[str, ...] | None):
        super().__init__(env_fns)
        self.info_keys = info_keys
        self.shared: SharedStepBuffers | None = None
        self.rows = slice(0, self.num_envs)

    def attach(self, name: str, n_envs: int, rows: slice) -> None:
        """Step from and into rows ``rows`` of the shared block ``name``."""
        self.shared = SharedStepBuffers(n_envs, self.observation_space, self.action_space, name)
        self.rows = rows
        arrays = self.shared.arrays
        # DummyVecEnv's own buffers become the shared rows: _save_obs writes in place.
        self.buf_obs[None] = arrays["observations"][rows]
        self.buf_rews = arrays["rewards"][rows]
        self.buf_dones = arrays["dones"][rows]

    def step_shared(self) -> tuple[list[dict], dict[int, dict]]:
        """Step every env on its shared action row; results go to the shared rows.

        Returns:
            The step infos, and the reset infos of the envs that auto-reset (by local
            index; the others' are unchanged, so they do not cross the pipe).
        """
        actions = self.shared.arrays["actions"][self.rows].copy()
        reset_infos = {}
        for i, env in enumerate(self.envs):
            obs, self.buf_rews[i], terminated, truncated, info = env.step(actions[i])
            self.buf_dones[i] = terminated or truncated
            info["TimeLimit.truncated"] = truncated and not terminated
            if self.buf_dones[i]:
                info["terminal_observation"] = obs
                obs, reset_infos[i] = env.reset()
                self.reset_infos[i] = reset_infos[i]
            self._save_obs(i, obs)
            if self.info_keys is not None:
                info = {k: info[k] for k in self.info_keys if k in info}
            self.buf_infos[i] = info
        return self.buf_infos, reset_infos

    def close(self) -> None:
        super().close()
        if self.shared is not None:
            self.buf_obs[None] = self.buf_rews = self.buf_dones = None
            self.shared.close()


def _worker(
    remote: Any,
    parent_remote: Any,
    env_fns: CloudpickleWrapper,
    info_keys: tuple[str, ...] | None,
) -> None:
    parent_remote.close()
    envs = _WorkerVecEnv(env_fns.var, info_keys)
    handlers: dict[str, Callable[[Any], Any]] = {
        "step": lambda _: envs.step_shared(),
        "attach": lambda data: envs.attach(*data),
        "reset": lambda data: _reset(envs, *data),
        "get_spaces": lambda _: (envs.observation_space, envs.action_space),
        "get_attr": lambda data: envs.get_attr(data[0], data[1]),
        "set_attr": lambda data: envs.set_attr(data[0], data[1], data[2]),
        "env_method": lambda data: envs.env_method(data[0], *data[1], indices=data[3], **data[2]),
        "is_wrapped": lambda data: envs.env_is_wrapped(data[0], data[1]),
        "render": lambda _: envs.get_images(),
    }
    try:
        while True:
            cmd, data = remote.recv()
            if cmd == "close":
                envs.close()
                remote.close()
                return
            remote.send(handlers[cmd](data))
    except (EOFError, KeyboardInterrupt):
        return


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

    Raises:
        ValueError: on a worker count outside [1, n_envs] or a non-array space.
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int,
        start_method: str | None = None,
        info_keys: Sequence[str] | None = None,
    ):
        n_envs = len(env_fns)
        if not 1 <= n_workers <= n_envs:
            raise ValueError(f"n_workers = {n_workers} must be in [1, n_envs = {n_envs}]")
        bounds = np.linspace(0, n_envs, n_workers + 1).round().astype(int)
        self.blocks = [range(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        method = start_method or (
            "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        )
        ctx = mp.get_context(method)
        # One resource tracker for the shared block, started here so that forked workers
        # inherit it rather than start their own (which would unlink the block at exit).
        resource_tracker.ensure_running()
        self.remotes, self.processes = [], []
        for block in self.blocks:
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in block])
            keys = None if info_keys is None else tuple(info_keys)
            proc = ctx.Process(target=_worker, args=(work_remote, remote, fns, keys), daemon=True)
            proc.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(proc)
        self.closed = False
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        try:
            _check_space(observation_space, "observation")
            _check_space(action_space, "action")
        except ValueError:
            self._stop_workers()
            raise
        self.shared = SharedStepBuffers(n_envs, observation_space, action_space)
        for remote, block in zip(self.remotes, self.blocks, strict=True):
            remote.send(("attach", (self.shared.shm.name, n_envs, slice(block.start, block.stop))))
        for remote in self.remotes:
            remote.recv()
        super().__init__(n_envs, observation_space, action_space)

    def _by_worker(self, indices: Any) -> list[tuple[Any, list[int]]]:
        """(remote, local indices) for each worker holding some of ``indices``."""
        wanted = set(self._get_indices(indices))
        out = []
        for remote, block in zip(self.remotes, self.blocks, strict=True):
            local = [i - block.start for i in block if i in wanted]
            if local:
                out.append((remote, local))
        return out

    def step_async(self, actions: np.ndarray) -> None:
        self.shared.arrays["actions"][:] = actions
        for remote in self.remotes:
            remote.send(("step", None))

    def step_wait(self) -> Any:
        infos = []
        for worker, block in enumerate(self.blocks):
            step_infos, reset_infos = self._receive(worker)
            infos += step_infos
            for i, reset_info in reset_infos.items():  # as SubprocVecEnv keeps them
                self.reset_infos[block.start + i] = reset_info
        arrays = self.shared.arrays
        return (
            arrays["observations"].copy(),
            arrays["rewards"].copy(),
            arrays["dones"].copy(),
            infos,
        )

    def _receive(self, worker: int) -> Any:
        """The reply of one worker; if it died, an error naming it and its envs."""
        try:
            return self.remotes[worker].recv()
        except EOFError as err:
            proc, block = self.processes[worker], self.blocks[worker]
            proc.join(_JOIN_TIMEOUT_S)
            raise RuntimeError(
                f"BatchedSubprocVecEnv worker {worker} (envs {block.start}-{block.stop - 1}) "
                f"exited with code {proc.exitcode}; its traceback is on stderr above"
            ) from err

    def reset(self) -> np.ndarray:
        for remote, block in zip(self.remotes, self.blocks, strict=True):
            # VecEnv.seed(s) gives env i the seed s + i: contiguous within a block.
            first_seed = self._seeds[block.start]
            remote.send(("reset", (first_seed, self._options[block.start : block.stop])))
        self.reset_infos = [info for remote in self.remotes for info in remote.recv()]
        self._reset_seeds()
        self._reset_options()
        return self.shared.arrays["observations"].copy()

    def _stop_workers(self) -> None:
        """Ask each worker to close, then join it; a worker that died (its env raised, or
        it was killed) or does not stop in ``_JOIN_TIMEOUT_S`` is terminated."""
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except OSError:  # BrokenPipeError: the worker is gone
                pass
        for proc in self.processes:
            proc.join(_JOIN_TIMEOUT_S)
            if proc.is_alive():
                proc.terminate()
                proc.join()
        self.closed = True

    def close(self) -> None:
        if self.closed:
            return
        try:
            self._stop_workers()
        finally:
            self.shared.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        for remote in self.remotes:
            remote.send(("render", None))
        return [image for remote in self.remotes for image in remote.recv()]

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("get_attr", (attr_name, local)))
        return [value for remote, _ in targets for value in remote.recv()]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("set_attr", (attr_name, value, local)))
        for remote, _ in targets:
            remote.recv()

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("env_method", (method_name, method_args, method_kwargs, local)))
        return [value for remote, _ in targets for value in remote.recv()]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("is_wrapped", (wrapper_class, local)))
        return [value for remote, _ in targets for value in remote.recv()]
