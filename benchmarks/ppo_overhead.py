"""Where a PPO iteration of ``srb-train`` goes: collection against update, and inside the
collection the vector env, the policy's forward pass, the observation normaliser and the
rollout buffer; the update's epochs on one torch thread and on all cores.

srb-train's SB3 model and vector env for the walk (``benchmarks/train_throughput.py``'s
``srb_train_rate`` path: 16 envs in ``BatchedSubprocVecEnv``, updates of 16 x 1024
samples, 10 epochs of minibatches of 256), with timers wrapped around the calls (wall
time, the main process's view: while it waits for the workers they step the envs). One
warm-up update, then ``--updates`` timed ones.

Also measured on their own, on the policy of the run: the collection's forward pass of
16 observations under ``torch.no_grad`` (what SB3 does), under ``torch.inference_mode``,
with ``torch.distributions``' argument validation off (SB3 leaves it on; it only
checks the Gaussian's parameters and samples, the numbers are the same), with both, and
with both and the closed-form forward pass (what srb-train's ``LeanPPO`` does); and the
update by SB3's ``PPO.train`` on the same rollout.

Usage: PYTHONPATH=. python benchmarks/ppo_overhead.py [--updates 2] [--qp-solver osqp]
"""

from __future__ import annotations

import argparse
import copy
import os
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize
from train_throughput import walk_config

from trainers import lean_ppo
from trainers.envs import make_training_env
from trainers.lean_ppo import LeanPPO, closed_form_forward, unchecked_distributions
from trainers.ppo_update import sample_actions
from trainers.train import new_model

#: Wall seconds per timed call site, summed over the timed updates.
SPENT_S: dict[str, float] = defaultdict(float)


def timed(name: str, fn: Callable) -> Callable:
    """``fn`` with its wall time added to ``SPENT_S[name]``."""

    def wrapper(*args, **kwargs):
        started = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            SPENT_S[name] += time.perf_counter() - started

    return wrapper


def instrument(model, env: VecNormalize) -> None:
    """Timers on the calls of one PPO iteration (instance attributes: SB3 calls them so)."""
    model.collect_rollouts = timed("collection", model.collect_rollouts)
    model.train = timed("update", model.train)
    # The collection's forward pass: LeanPPO binds lean_ppo.sample_actions at each
    # collection (closed_form_forward).
    lean_ppo.sample_actions = timed("  policy forward pass", lean_ppo.sample_actions)
    env.venv.step_wait = timed("  vector env step (workers, pipes)", env.venv.step_wait)
    env.venv.step_async = timed("  vector env step (workers, pipes)", env.venv.step_async)
    env.obs_rms.update = timed("  normaliser", env.obs_rms.update)
    env.normalize_obs = timed("  normaliser", env.normalize_obs)
    buffer = model.rollout_buffer
    buffer.add = timed("  rollout buffer add", buffer.add)
    buffer.compute_returns_and_advantage = timed(
        "  returns and advantages", buffer.compute_returns_and_advantage
    )


def forward_us(policy, obs: torch.Tensor, context: Callable, calls: int = 2000) -> float:
    """Microseconds per forward pass of ``obs`` under ``context`` (best of 3)."""
    best = np.inf
    for _ in range(3):
        started = time.perf_counter()
        for _ in range(calls):
            with context():
                policy(obs)
        best = min(best, (time.perf_counter() - started) / calls * 1e6)
    return best


def update_s(model, threads: int, train: Callable) -> float:
    """Seconds of one update (10 epochs over the buffer) by ``train(model)`` on
    ``threads`` torch threads, from a copy of the weights and optimiser state (the run's
    are put back)."""
    state = {k: v.clone() for k, v in model.policy.state_dict().items()}
    optimiser = copy.deepcopy(model.policy.optimizer.state_dict())  # Adam steps it in place
    torch.set_num_threads(threads)
    started = time.perf_counter()
    with unchecked_distributions():  # as in srb-train's learn
        train(model)
    spent = time.perf_counter() - started
    torch.set_num_threads(1)
    model.policy.load_state_dict(state)
    model.policy.optimizer.load_state_dict(optimiser)
    return spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--updates", type=int, default=2)
    parser.add_argument("--qp-solver", default="osqp", choices=("osqp", "box"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = walk_config(args.qp_solver)
    env = VecNormalize(make_training_env(config), norm_reward=False, gamma=config.ppo.gamma)
    print(f"walk, qp_solver {args.qp_solver}, load average {os.getloadavg()[0]:.1f} at start")
    try:
        with tempfile.TemporaryDirectory() as run_dir:
            model = new_model(config, env, Path(run_dir))
            model.learn(config.ppo.samples_per_update)  # warm-up
            instrument(model, env)
            started = time.perf_counter()
            model.learn(args.updates * config.ppo.samples_per_update, reset_num_timesteps=False)
            total = time.perf_counter() - started
            del model.train  # untimed from here on
            lean_ppo.sample_actions = sample_actions
            threads = {n: update_s(model, n, LeanPPO.train) for n in (1, os.cpu_count() or 1)}
            sb3_update_s = update_s(model, 1, PPO.train)
            obs = VecNormalize.normalize_obs(env, env.get_original_obs())
            policy, obs = model.policy, torch.as_tensor(obs).float()
            grad_us = forward_us(policy, obs, torch.no_grad)
            inference_us = forward_us(policy, obs, torch.inference_mode)
            with unchecked_distributions():
                unchecked_us = forward_us(policy, obs, torch.no_grad)
                checked_off_us = forward_us(policy, obs, torch.inference_mode)
                with closed_form_forward(policy):
                    lean_us = forward_us(policy, obs, torch.inference_mode)
    finally:
        env.close()
    samples = args.updates * config.ppo.samples_per_update
    steps = samples // config.n_envs
    print(f"{samples} samples in {total:.2f} s: {samples / total:.0f} samples/s\n")
    print("| part | s per update | share | per vector step (us) |\n| --- | --- | --- | --- |")
    for name, spent in SPENT_S.items():
        per_step = f"{spent / steps * 1e6:.0f}" if name.startswith("  ") else ""
        share = f"{spent / total:.0%}"
        print(f"| {name} | {spent / args.updates:.3f} | {share} | {per_step} |")
    timed_parts = sum(v for k, v in SPENT_S.items() if k.startswith("  "))
    rest = SPENT_S["collection"] - timed_parts
    print(
        f"| collection, the rest (SB3's loop, callbacks) | {rest / args.updates:.3f} | "
        f"{rest / total:.0%} | {rest / steps * 1e6:.0f} |"
    )
    print(
        f"\nupdate on 1 torch thread {threads[1]:.3f} s, on {max(threads)} "
        f"{threads[max(threads)]:.3f} s; SB3's PPO.train on the same rollout, 1 thread, "
        f"{sb3_update_s:.3f} s"
    )
    print(
        f"forward pass of {config.n_envs} observations: no_grad {grad_us:.0f} us, "
        f"inference_mode {inference_us:.0f} us, no_grad without distribution checks "
        f"{unchecked_us:.0f} us, both {checked_off_us:.0f} us, both and the closed-form "
        f"forward (srb-train's) {lean_us:.0f} us"
    )
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
