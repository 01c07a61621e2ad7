"""The command lines of ``trainers``, in one place, with one spelling per option.

Every command that runs a policy takes it as its first argument (a shipped name, a run
directory, a ``policy.json``, a ``model.zip`` with its policy file, or ``zero``) with
``--trust-pickle``; every one that makes envs takes ``--env`` and ``--env-kwargs``; runs
of episodes take ``--episodes``, ``--episode-s`` and ``--seed``; outputs are ``--out``
(``-o``) and ``--video``. Bad input is reported as ``PROG: message`` with exit status 2,
before any work where it can be checked up front.

=================  ==========================================  ==========================
command            what                                        logic
=================  ==========================================  ==========================
``srb-train``      PPO training, resumable                     :mod:`trainers.train`
``srb-eval``       a policy for K seeded episodes              :mod:`trainers.evaluate`
``srb-rollout``    a rollout file (and video) for ``mmik``     :mod:`trainers.rollout`
``srb-robustness`` zero-shot survival on terrains and pushes   :mod:`trainers.robustness`
``srb-curves``     learning curves and convergence             :mod:`trainers.curves`
``srb-export-policy``  an SB3 model to a policy file           :mod:`trainers.export_policy`
``srb-policy-settings``  a policy file's env keywords          :mod:`trainers.policy_file`
=================  ==========================================  ==========================
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from srb_env.atomic import NotWritableError, atomic_path, check_writable
from srb_env.fields import json_object
from srb_env.rollout_file import save_rollout
from trainers import curves, evaluate, export_policy, policy_file, robustness, rollout, train
from trainers.config import (
    BACKENDS,
    VEC_ENV_KINDS,
    ConfigError,
    CurriculumConfig,
    PpoConfig,
    TrainConfig,
    load_config_file,
)
from trainers.envs import make_env
from trainers.policy import Policy, resolve_policy
from trainers.run_lock import RunLockedError
from trainers.video import VIDEO_FPS, FrameGrabber, check_video_path

#: The errors a command reports as bad input (exit status 2) instead of a traceback.
USER_ERRORS = (ConfigError, FileNotFoundError, NotWritableError, RunLockedError)
#: Also bad input for the commands that only read and evaluate (a bad keyword or value
#: raised by the env or a file loader); training keeps their tracebacks.
EVAL_ERRORS = (*USER_ERRORS, ValueError, TypeError)


def _parser(prog: str, module) -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog=prog, description=module.__doc__.split("\n\n")[0])


def _run(
    prog: str, body: Callable[[], int], errors: tuple[type[Exception], ...] = EVAL_ERRORS
) -> int:
    """``body()``, its user ``errors`` printed as ``prog: message`` with exit status 2."""
    try:
        return body()
    except errors as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 2


def add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    """The policy argument and ``--trust-pickle``."""
    parser.add_argument(
        "policy",
        help="shipped policy name, run directory, policy.json, model.zip (with its policy "
        "file), or 'zero'",
    )
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also read an SB3 model.zip that has no policy file (unpickling it runs any "
        "code it carries: only for files you trust)",
    )


def add_env_arguments(parser: argparse.ArgumentParser, env_dest: str = "env") -> None:
    """``--env`` and ``--env-kwargs``."""
    parser.add_argument(
        "--env", dest=env_dest, help="Gymnasium id (default: the policy's training env)"
    )
    parser.add_argument(
        "--env-kwargs",
        type=json_object,
        default=None,
        help='JSON object of env keywords, e.g. \'{"terrain": {"kind": "slope"}}\'',
    )


def add_episode_arguments(parser: argparse.ArgumentParser) -> None:
    """``--episodes``, ``--episode-s`` and ``--seed`` of a run of seeded episodes."""
    parser.add_argument("--episodes", type=int, default=10, help="episodes (default 10)")
    parser.add_argument(
        "--episode-s", type=float, default=10.0, help="episode length (s, default 10)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")


def add_video_argument(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--video", type=Path, help=f"video of {what} (.mp4 or .gif)")


def _check_episodes(episodes: int) -> None:
    if episodes < 1:
        raise ValueError(f"--episodes {episodes} must be >= 1")


def _check_video(video: Path | None) -> FrameGrabber | None:
    """A frame grabber for ``--video`` after checking its name and folder, or None."""
    if video is None:
        return None
    check_video_path(video)
    check_writable(video.parent, "--video")
    return FrameGrabber()


# ---------------------------------------------------------------------------- srb-eval


def eval_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-eval", evaluate)
    add_policy_arguments(parser)
    add_env_arguments(parser)
    add_episode_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("out/eval"), help="report directory")
    add_video_argument(parser, "the first episode")
    args = parser.parse_args(argv)

    def body() -> int:
        _check_episodes(args.episodes)
        check_writable(args.out, "--out")
        video = _check_video(args.video)
        policy = Policy.load(args.policy, args.trust_pickle)
        env_id, env_kwargs = policy.env_for(
            args.env, {"episode_s": args.episode_s, **(args.env_kwargs or {})}
        )
        stats = evaluate.evaluate(policy, env_id, env_kwargs, args.episodes, args.seed, video)
        summary = evaluate.EvalSummary.of(stats)
        title = f"{args.policy} on {env_id} {json.dumps(env_kwargs)}"
        evaluate.write_reports(args.out, title, stats, summary)
        print(title)
        print(evaluate.markdown_table([summary.__dict__]))
        print(f"reports: {args.out / 'report.md'}, {args.out / 'episodes.csv'}")
        if video is not None:
            print(f"video: {video.save(args.video)}")
        return 0

    return _run("srb-eval", body)


# ---------------------------------------------------------------------------- srb-rollout


def rollout_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-rollout", rollout)
    add_policy_arguments(parser)
    parser.add_argument("-o", "--out", type=Path, required=True, help="rollout file (.npz)")
    add_env_arguments(parser)
    parser.add_argument("--seconds", type=float, default=10.0, help="length (s, default 10)")
    parser.add_argument("--seed", type=int, default=0, help="the episode's seed")
    parser.add_argument(
        "--plan",
        type=Path,
        help="TOML plan: [[segment]] duration_s, optional heading_deg (relative to the "
        "start), controller (a policy; POLICY until the first) and blend_s (its blend in, "
        "s); the rollout lasts the plan (docs/steering.md)",
    )
    add_video_argument(parser, "the SRB")
    args = parser.parse_args(argv)

    def body() -> int:
        rollout.check_rollout_path(args.out)
        check_writable(args.out.parent, "-o")
        given = args.env_kwargs or {}
        video = _check_video(args.video)
        if args.plan is not None:
            env, fell, _, _ = rollout.record_plan(
                rollout.load_plan(args.plan),
                args.policy,
                given,
                args.seed,
                args.env,
                video,
                args.trust_pickle,
            )
        else:
            policy = Policy.load(args.policy, args.trust_pickle)
            env_id, env_kwargs = policy.env_for(args.env, given)
            env, fell = rollout.record_rollout(
                policy, env_id, env_kwargs, args.seconds, args.seed, video
            )
        recorded = env.rollout()
        path = save_rollout(args.out, recorded)
        env.close()
        note = f" (ended early: {fell})" if fell else ""
        print(f"rollout: {path}, {recorded.num_steps} steps, {recorded.time_s[-1]:.2f} s{note}")
        if video is not None:
            frames = len(video.frames)
            print(f"video: {video.save(args.video)}, {frames} frames at {VIDEO_FPS:.0f} fps")
        return 0

    return _run("srb-rollout", body)


# ---------------------------------------------------------------------------- srb-robustness


def robustness_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-robustness", robustness)
    add_policy_arguments(parser)
    parser.add_argument("--env", help="Gymnasium id (default: the policy's training env)")
    add_episode_arguments(parser)
    parser.add_argument("--out", type=Path, default=Path("out/robustness"), help="report folder")
    args = parser.parse_args(argv)

    def body() -> int:
        _check_episodes(args.episodes)
        check_writable(args.out, "--out")
        policy = Policy.load(args.policy, args.trust_pickle)
        rows, env_id = [], args.env
        for case in tqdm(robustness.default_cases(), unit="case"):
            env_id, kwargs = policy.env_for(
                args.env, {"episode_s": args.episode_s, **case.env_kwargs}
            )
            stats = evaluate.evaluate(policy, env_id, kwargs, args.episodes, args.seed)
            summary = evaluate.EvalSummary.of(stats)
            rows.append(
                {
                    "category": case.category,
                    "parameter": case.parameter,
                    "value": case.value,
                    **summary.__dict__,
                }
            )
        title = (
            f"{args.policy} on {env_id}, {args.episodes} x {args.episode_s:g} s episodes per case"
        )
        table = evaluate.markdown_table(rows)
        with atomic_path(args.out / "robustness.md") as tmp:
            tmp.write_text(f"# {title}\n\n{table}\n")
        plot = robustness.plot_robustness(rows, title, args.out / "robustness.png")
        print(title)
        print(table)
        print(f"report: {args.out / 'robustness.md'}, plot: {plot}")
        return 0

    return _run("srb-robustness", body)


# ---------------------------------------------------------------------------- srb-curves


def curves_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-curves", curves)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories")
    parser.add_argument(
        "-o", "--out", type=Path, default=Path("out/learning_curves.png"), help="plot (.png)"
    )
    args = parser.parse_args(argv)

    def body() -> int:
        read = [curves.Curve.read(run) for run in args.runs]
        print("| run | converged at (samples) | wall time (min) | survival | COM error (cm) |")
        print("| --- | --- | --- | --- | --- |")
        for c in read:
            i = c.converged_index()
            at = (
                f"{c.samples[i]} | {c.wall_s[i] / 60:.1f}" if i is not None else "not converged | -"
            )
            j = -1 if i is None else i
            print(f"| {c.name} | {at} | {c.survival[j]:.2f} | {c.com_error_cm[j]:.1f} |")
        print(f"plot: {curves.plot_curves(read, args.out)}")
        return 0

    return _run("srb-curves", body)


# ---------------------------------------------------------------------------- srb-export-policy


def export_policy_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-export-policy", export_policy)
    parser.add_argument("model", type=Path, nargs="+", help="model.zip or its run directory")
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="required: reading SB3 files unpickles them, which runs code they carry",
    )
    parser.add_argument(
        "--sb3-export",
        action="store_true",
        help="also rewrite vecnormalize.pkl with the policy file's statistics",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        if not args.trust_pickle:
            raise ValueError(
                "reading SB3 files unpickles them, and unpickling runs any code their author "
                "put in; pass --trust-pickle if you trust their source"
            )
        for given in args.model:
            model_path = given / "model.zip" if given.is_dir() else given
            if not model_path.is_file():
                raise FileNotFoundError(f"{model_path}: no such model file")
            path = export_policy.export_policy(model_path, args.sb3_export)
            print(f"policy file: {path}, {path.with_suffix('.npz')}")
        return 0

    return _run("srb-export-policy", body)


# ---------------------------------------------------------------------------- srb-policy-settings


def policy_settings_main(argv: list[str] | None = None) -> int:
    parser = _parser("srb-policy-settings", policy_file)
    parser.add_argument("policy", help="shipped policy name, run directory or policy.json")
    parser.add_argument(
        "--run-kwargs",
        type=json_object,
        help="replace its run-time keywords (JSON object, {} for none); checked by making "
        "its env with them first",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        path = resolve_policy(args.policy)
        if path.suffix != ".json":
            raise ValueError(f"{path}: not a policy file (convert it with srb-export-policy)")
        contents = policy_file.read_policy_file(path)
        if args.run_kwargs is not None:
            contents = dataclasses.replace(contents, run_kwargs=args.run_kwargs)
        env_id, plays_with = Policy.of_file(args.policy, contents).env_for(None, {})
        if args.run_kwargs is not None:  # the env made with them first, as they will play
            make_env(env_id, plays_with).close()
            policy_file.write_run_kwargs(path, args.run_kwargs)
        settings = {
            "policy": str(path),
            "env_id": env_id,
            "env_kwargs": contents.env_kwargs,
            "run_kwargs": contents.run_kwargs,
            "plays_with": plays_with,
        }
        print(json.dumps(settings, indent=2))
        return 0

    return _run("srb-policy-settings", body)


# ---------------------------------------------------------------------------- srb-train


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _train_parser() -> argparse.ArgumentParser:
    parser = _parser("srb-train", train)
    parser.add_argument("--config", type=Path, help="TOML or JSON file of TrainConfig fields")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    parser.add_argument("--env", dest="env_id", help="Gymnasium id (default SRBTrack-Walk-v0)")
    parser.add_argument(
        "--env-kwargs", type=json_object, help='JSON object, e.g. \'{"terrain": "flat"}\''
    )
    for name in (
        "n_envs",
        "n_workers",
        "seed",
        "total_steps",
        "checkpoint_every",
        "eval_every",
        "eval_episodes",
    ):
        parser.add_argument(_flag(name), dest=name, type=lambda s: int(float(s)))
    parser.add_argument("--vec-env", dest="vec_env", choices=VEC_ENV_KINDS)
    parser.add_argument(
        "--backend", choices=BACKENDS, help="sb3 (default) or rllib (Ray RLlib, the ray extra)"
    )
    parser.add_argument(
        "--env-runners",
        dest="env_runners",
        type=int,
        help="rllib: env runner processes (default 0: one per core of this machine)",
    )
    parser.add_argument(
        "--address",
        dest="ray_address",
        help="rllib: the Ray cluster to join ('auto': the one `ray start --head` began here)",
    )
    parser.add_argument("--eval-episode-s", dest="eval_episode_s", type=float)
    parser.add_argument(
        "--init-from",
        dest="init_from",
        help="start from this policy's weights and statistics (shipped name or run dir)",
    )
    parser.add_argument(
        "--trust-pickle",
        action="store_true",
        help="let --init-from read an SB3 model.zip without a policy file (unpickling it "
        "runs any code it carries: only for files you trust)",
    )
    for f in dataclasses.fields(PpoConfig):
        parser.add_argument(
            _flag(f.name),
            dest=f"ppo.{f.name}",
            type=type(f.default),
            help=f"PPO {f.name} (default {f.default})",
        )
    parser.add_argument(
        "--curriculum",
        dest="curriculum.enabled",
        action="store_const",
        const=True,
        help="raise env_kwargs.randomize's level as the training episodes survive",
    )
    for f in dataclasses.fields(CurriculumConfig):
        if f.name != "enabled":
            parser.add_argument(
                _flag(f"curriculum_{f.name}"),
                dest=f"curriculum.{f.name}",
                type=float if f.name != "window_episodes" else int,
                help=f"curriculum {f.name} (default {f.default})",
            )
    return parser


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The config file (or a resumed run's saved config, or the defaults) plus flags."""
    saved = args.out / "config.json"
    if args.config is not None:
        config = load_config_file(args.config)
    elif args.resume and saved.is_file():
        config = load_config_file(saved)
    else:
        config = TrainConfig()
    if args.resume and args.init_from is not None:
        raise ConfigError(
            "--init-from starts a new run; --resume continues one from its checkpoint"
        )
    skip = {"config", "out", "resume", "trust_pickle"}
    changes = {k: v for k, v in vars(args).items() if k not in skip and v is not None}
    return config.replace(**changes) if changes else config


def train_main(argv: list[str] | None = None) -> int:
    args = _train_parser().parse_args(argv)

    def body() -> int:
        config = config_from_args(args)
        path = train.train(config, args.out, resume=args.resume, trust_pickle=args.trust_pickle)
        export = path.with_name("model.zip")
        print(f"policy: {path}" + (f" (SB3 export: {export})" if export.is_file() else ""))
        return 0

    return _run("srb-train", body, USER_ERRORS)


#: Every command by its name, for ``python -m trainers.cli NAME ...`` (no console script).
COMMANDS: dict[str, Callable[[list[str] | None], int]] = {
    "srb-train": train_main,
    "srb-eval": eval_main,
    "srb-rollout": rollout_main,
    "srb-robustness": robustness_main,
    "srb-curves": curves_main,
    "srb-export-policy": export_policy_main,
    "srb-policy-settings": policy_settings_main,
}


def main(argv: list[str] | None = None) -> int:
    """``python -m trainers.cli COMMAND ARGS...``: run one of :data:`COMMANDS`."""
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] not in COMMANDS:
        print(f"usage: python -m trainers.cli {{{','.join(COMMANDS)}}} ...", file=sys.stderr)
        return 2
    return COMMANDS[argv[0]](argv[1:])


if __name__ == "__main__":
    sys.exit(main())
