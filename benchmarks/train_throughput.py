"""Training throughput of ``srb-train`` (samples/s of whole PPO iterations: collection
plus update) against SB3 PPO on Gymnasium's MuJoCo ``Humanoid-v5`` with the same
networks and settings, and against an earlier revision of this project.

Every case is srb-train's SB3 path as it trains (``trainers.train.new_model`` on
``trainers.envs.make_training_env`` under ``VecNormalize``, one torch thread): 16 envs,
updates of 16 x 1024 samples, 10 epochs of minibatches of 256, separate 2 x 64 tanh
policy and value MLPs; the ``Humanoid-v5`` cases run SB3's own ``PPO`` class on it (not
srb-train's ``LeanPPO``). Only the env (and its vector env) differs:

  - ``SRBTrack-Walk-v0`` in ``BatchedSubprocVecEnv`` (16 envs / one worker per core, as
    srb-train runs it), once per contact-QP solver of ``--qp-solvers``;
  - ``Humanoid-v5`` (``gymnasium[mujoco]``) in SB3's ``DummyVecEnv`` (16 envs in the
    main process, SB3's default) and in ``BatchedSubprocVecEnv`` (as above).

Each case: one warm-up update, then ``--updates`` timed ones; the cases alternate over
``--repeats`` rounds and the best round counts, so ratios are taken under the same load.
With ``--previous REV`` srb-train's walk is also measured at that git revision (its own
default solver, or ``--previous-qp-solver``) and at this tree, in subprocesses
alternating with each other.

Usage: PYTHONPATH=. python benchmarks/train_throughput.py [--updates 2] [--repeats 2]
       [--qp-solvers osqp,box] [--previous 076724d] [--previous-qp-solver box]
       [--no-humanoid]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from git_revisions import ROOT, figures_of, revision_tree

HUMANOID = "Humanoid-v5"


def srb_train_rate(config, updates: int) -> float:
    """Samples per second of ``updates`` PPO updates (collection and update) of srb-train's
    SB3 model and vector env for ``config`` (a ``trainers.config.TrainConfig``), after a
    warm-up update."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from trainers.envs import make_training_env
    from trainers.train import new_model

    torch.set_num_threads(1)  # as srb-train
    env = VecNormalize(
        make_training_env(config), norm_obs=True, norm_reward=False, gamma=config.ppo.gamma
    )
    try:
        with tempfile.TemporaryDirectory() as run_dir:
            model = new_model(config, env, Path(run_dir))
            if config.env_id == HUMANOID:  # the peer: SB3's own PPO, collection and update
                model.__class__ = PPO
            per_update = config.ppo.samples_per_update
            model.learn(per_update)
            started = time.perf_counter()
            model.learn(updates * per_update, reset_num_timesteps=False)
            return updates * per_update / (time.perf_counter() - started)
    finally:
        env.close()


def walk_config(qp_solver: str | None, **changes):
    """srb-train's default walk config, with ``qp_solver`` if given (None: the tree's
    default, for revisions that have no such keyword)."""
    from trainers.config import TrainConfig

    kwargs = {} if qp_solver is None else {"qp_solver": qp_solver}
    return TrainConfig(env_kwargs=kwargs, **changes)


def previous_rates(rev: str, solvers: list[str], args: argparse.Namespace) -> dict[str, float]:
    """Best samples/s of srb-train's walk at revision ``rev`` and at this tree (per solver),
    in subprocesses alternating over ``args.repeats`` rounds."""
    best: dict[str, float] = {}
    options = ["--updates", str(args.updates)]
    with revision_tree(rev) as tmp:
        solver = args.previous_qp_solver
        runs = [(f"{rev} ({solver or 'its default solver'})", tmp, solver)]
        runs += [(f"this tree, {s}", ROOT, s) for s in solvers]
        for _ in range(args.repeats):
            for name, tree, solver in runs:
                (rate,) = figures_of(tree, __file__, [*options, "--case-only", solver or "-"])
                best[name] = max(best.get(name, 0.0), rate)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--updates", type=int, default=2, help="timed updates per case")
    parser.add_argument("--repeats", type=int, default=2, help="alternating rounds")
    parser.add_argument("--qp-solvers", default="osqp,box")
    parser.add_argument("--previous", default="", help="git revision compared ('' to skip)")
    parser.add_argument(
        "--previous-qp-solver", default="", help="qp_solver at --previous ('': its default)"
    )
    parser.add_argument("--no-humanoid", action="store_true", help="skip the Humanoid-v5 cases")
    parser.add_argument("--case-only", help=argparse.SUPPRESS)  # a --previous subprocess
    args = parser.parse_args()
    if args.case_only:
        solver = None if args.case_only == "-" else args.case_only
        print(srb_train_rate(walk_config(solver), args.updates))
        return
    from trainers.config import TrainConfig

    solvers = args.qp_solvers.split(",")
    cases = {f"srb-train, SRBTrack-Walk-v0, {s}": walk_config(s) for s in solvers}
    if not args.no_humanoid:
        for kind, name in (("dummy", "DummyVecEnv"), ("batched", "BatchedSubprocVecEnv")):
            cases[f"SB3 PPO, {HUMANOID}, {name}"] = TrainConfig(env_id=HUMANOID, vec_env=kind)
    cores = os.cpu_count() or 1
    print(
        f"16 envs, 16 x 1024 samples per update, {args.updates} timed updates per case, best "
        f"of {args.repeats} alternating rounds; {cores} cores, load average "
        f"{os.getloadavg()[0]:.1f} at start",
        flush=True,
    )
    best: dict[str, float] = {}
    for _ in range(args.repeats):
        for name, config in cases.items():
            best[name] = max(best.get(name, 0.0), srb_train_rate(config, args.updates))
    humanoid = max((r for n, r in best.items() if HUMANOID in n), default=None)
    for name, rate in best.items():
        ratio = f"  x{rate / humanoid:.2f} of the faster {HUMANOID}" if humanoid else ""
        print(f"{name:50s} {rate:8.0f} samples/s{ratio}")
    if args.previous:
        rates = previous_rates(args.previous, solvers, args)
        base = next(iter(rates.values()))  # the previous revision's
        for name, rate in rates.items():
            print(f"srb-train, {name:36s} {rate:8.0f} samples/s  x{rate / base:.2f}")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
