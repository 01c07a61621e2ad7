"""A vector env with few worker processes, each stepping several envs in turn.

``SubprocVecEnv`` runs one process per env: with many envs on few cores the pipes
and context switches cost more than a fast env's step. Here each of ``n_workers``
processes owns a ``DummyVecEnv`` of its share of the envs, so one round trip per
worker carries a batch. The env-facing behaviour (auto-reset, ``terminal_observation``,
``TimeLimit.truncated``, seeding) is ``DummyVecEnv``'s. ``benchmarks/vec_env_throughput.py``
measures the difference.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper


def _worker(remote: Any, parent_remote: Any, env_fns: CloudpickleWrapper) -> None:
    parent_remote.close()
    envs = DummyVecEnv(env_fns.var)
    handlers: dict[str, Callable[[Any], Any]] = {
        "step": lambda actions: envs.step(actions),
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


def _reset(envs: DummyVecEnv, first_seed: int | None, options: list[dict]) -> tuple[Any, list]:
    """Reset the worker's envs; seeded envs get ``first_seed + local index``."""
    if first_seed is not None:
        envs.seed(first_seed)
    envs.set_options(options)
    return envs.reset(), envs.reset_infos


class BatchedSubprocVecEnv(VecEnv):
    """``len(env_fns)`` envs spread over ``n_workers`` processes (contiguous blocks).

    Args:
        env_fns: one picklable factory per env.
        n_workers: processes; at most one per env.
        start_method: multiprocessing start method (default: forkserver where available).
    """

    def __init__(
        self,
        env_fns: Sequence[Callable[[], gym.Env]],
        n_workers: int,
        start_method: str | None = None,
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
        self.remotes, self.processes = [], []
        for block in self.blocks:
            remote, work_remote = ctx.Pipe()
            fns = CloudpickleWrapper([env_fns[i] for i in block])
            proc = ctx.Process(target=_worker, args=(work_remote, remote, fns), daemon=True)
            proc.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(proc)
        self.remotes[0].send(("get_spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        self.closed = False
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
        for remote, block in zip(self.remotes, self.blocks, strict=True):
            remote.send(("step", actions[block.start : block.stop]))

    def step_wait(self) -> Any:
        results = [remote.recv() for remote in self.remotes]
        obs, rewards, dones, infos = zip(*results, strict=True)
        return (
            np.concatenate(obs),
            np.concatenate(rewards),
            np.concatenate(dones),
            [info for worker in infos for info in worker],
        )

    def reset(self) -> np.ndarray:
        for remote, block in zip(self.remotes, self.blocks, strict=True):
            # VecEnv.seed(s) gives env i the seed s + i: contiguous within a block.
            first_seed = self._seeds[block.start]
            remote.send(("reset", (first_seed, self._options[block.start : block.stop])))
        results = [remote.recv() for remote in self.remotes]
        self.reset_infos = [info for _, infos in results for info in infos]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([obs for obs, _ in results])

    def close(self) -> None:
        if self.closed:
            return
        for remote in self.remotes:
            remote.send(("close", None))
        for proc in self.processes:
            proc.join()
        self.closed = True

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
