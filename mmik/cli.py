"""``mmik``: deltas from a baseline rollout, and full-body motion from an SRB rollout.

    mmik reference walk -o walk_ref.npz --duration 10
    mmik delta BASELINE.npz -o deltas.npz [--bins 32] [--fps 30]
    mmik retarget ROLLOUT.npz -o out.npz [--deltas deltas.npz | --no-deltas]
                  [--off com|velocity] [--video out.mp4|out.gif] [--still out.png]
                  [--still-start 0] [--side-by-side]
                  [--fps 30] [--bvh-units m|cm] [--bvh-forward +x|+z|-x|-z]
    mmik quality ROLLOUT.npz [--deltas deltas.npz] [--off com|velocity] [--json out.json]
    mmik quality --reference walk [--seconds 15] [--rate 1] [--json out.json]

``retarget`` writes ``out.npz`` (configurations) and ``out.bvh`` beside it, and the
video or still if asked. Without ``--deltas``, the deltas are computed from a
reference rollout of the clip (4 cycles), the stand-in baseline until a policy exists;
``--no-deltas`` then switches off the COM-frame and centroidal-velocity deltas
(section 6.3); ``--off com`` or ``--off velocity`` switches off one of them, for the
term-by-term ablation. ``quality`` retargets without writing the motion and prints the
figures of ``mmik.quality``; with ``--reference CLIP`` it scores the clip itself played
back on the same frame grid (the floor), ``--rate`` times its speed. Every input is
checked before any computation; outputs are written all at once or not at all.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from mmik.deltas import (
    DEFAULT_FPS,
    DEFAULT_NUM_BINS,
    Deltas,
    DeltasFormatError,
    compute_deltas,
    load_deltas,
    save_deltas,
)
from mmik.identity import RolloutMismatchError, check_identity, load_rollout_motion
from mmik.output import VIDEO_SUFFIXES, result_motion, save_npz, write_outputs
from mmik.quality import clip_quality, quality_report
from mmik.reference_rollout import reference_rollout
from mmik.retarget import retarget
from mmik.solver import MMIKWeights, SolverParams
from srb_env.atomic import NotWritableError, atomic_path, check_writable
from srb_env.fields import json_object
from srb_env.locations import policies_dir
from srb_env.motion import Motion, MotionFormatError, write_bvh
from srb_env.motion.bvh_writer import BVH_FORWARD_AXES
from srb_env.reference import ReferenceSRB
from srb_env.reference.clip import load_clip
from srb_env.rollout_file import (
    Rollout,
    RolloutFormatError,
    load_rollout,
    motion_meta,
    save_rollout,
)

#: Cycles of the reference rollout used as the baseline when no deltas are given.
STAND_IN_CYCLES = 4
#: ``--bvh-units``: file units per metre.
BVH_UNITS_PER_M = {"m": 1.0, "cm": 100.0}
#: The still's 5 frames are spread over this many seconds from ``--still-start``.
STILL_SPAN_S = 1.2


class UsageError(ValueError):
    """Bad arguments (checked before any computation)."""


def _check_fps(fps: float) -> float:
    if not (np.isfinite(fps) and fps > 0):
        raise UsageError(f"--fps must be > 0, got {fps}")
    return fps


def _writable_dir(path: Path) -> None:
    try:
        check_writable(path.parent, "the folder")
    except NotWritableError as err:
        raise UsageError(f"{path}: cannot create a file there ({err})") from err


def stand_in_deltas(motion: Motion, ref: ReferenceSRB, num_bins: int, fps: float) -> Deltas:
    """Deltas from a reference rollout of ``STAND_IN_CYCLES`` cycles at ``fps``."""
    baseline = reference_rollout(motion, ref, STAND_IN_CYCLES * ref.duration_s, 1.0 / fps)
    return compute_deltas(baseline, motion, ref, num_bins, fps, source="<reference rollout>")


def cmd_reference(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.suffix != ".npz":
        raise UsageError(f"{out}: the rollout file must end in .npz")
    _writable_dir(out)
    clip = load_clip(args.motion, _clip_settings(args))
    motion, ref = clip.motion, clip.ref
    roll = reference_rollout(
        motion, ref, args.duration, 1.0 / _check_fps(args.rate), hold_stance=args.hold_stance
    )
    save_rollout(out, roll)
    print(f"wrote {out}: {roll.num_steps} steps of {motion.name} ({roll.time_s[-1]:.2f} s)")
    return 0


def cmd_delta(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if out.suffix != ".npz":
        raise UsageError(f"{out}: the deltas file must end in .npz")
    if args.bins < 2:
        raise UsageError(f"--bins must be >= 2, got {args.bins}")
    _writable_dir(out)
    fps = _check_fps(args.fps)
    baseline = load_rollout(args.baseline)
    motion, ref = load_rollout_motion(baseline, args.baseline, args.motion)
    deltas = compute_deltas(baseline, motion, ref, args.bins, fps, source=str(args.baseline))
    save_deltas(out, deltas)
    cycles = (baseline.reference_time_s[-1] - baseline.reference_time_s[0]) / ref.duration_s
    print(
        f"wrote {out}: {args.bins} phase bins from {cycles:.1f} cycles of {motion.name}; "
        f"empty bins {int((deltas.samples == 0).sum())}"
    )
    return 0


def _retarget_inputs(args: argparse.Namespace, fps: float):
    """Rollout, clip, reference and the deltas (with ``--no-deltas`` / ``--off`` applied)."""
    if args.deltas and args.no_deltas:
        raise UsageError("--deltas and --no-deltas exclude each other")
    rollout = load_rollout(args.rollout)
    motion, ref = load_rollout_motion(rollout, args.rollout, args.motion)
    if args.deltas:
        deltas = load_deltas(args.deltas)
        check_identity(deltas.meta.get("motion") or {}, motion, ref, args.deltas, "deltas file")
        if abs(deltas.dt_s * fps - 1.0) > 1e-6:
            raise UsageError(
                f"{args.deltas}: deltas were computed at {1 / deltas.dt_s:g} fps; "
                f"retarget with --fps {1 / deltas.dt_s:g} or recompute them at {fps:g}"
            )
        source = str(args.deltas)
    else:
        deltas = stand_in_deltas(motion, ref, DEFAULT_NUM_BINS, fps)
        source = "reference rollout (stand-in baseline)"
    off = set(args.off or []) | ({"com", "velocity"} if args.no_deltas else set())
    deltas = deltas_without(deltas, off)
    if rollout.time_s[-1] - rollout.time_s[0] < 1.0 / fps:
        raise UsageError(f"{args.rollout}: the rollout is shorter than two output frames")
    more = tuple(
        (m, r, deltas_without(d, off)) for m, r, d in controller_clips(rollout, args.rollout, fps)
    )
    return rollout, motion, ref, deltas, source, sorted(off), more


def controller_clips(
    rollout: Rollout, source: str, fps: float
) -> list[tuple[Motion, ReferenceSRB, Deltas]]:
    """Clip, reference and deltas of controllers 1, 2, ... of a rollout that blends
    controllers (``meta["controllers"]``): each clip as its entry names it (checked), the
    deltas its shipped policy ships at ``fps`` (``assets/policies/NAME/deltas.npz``), else
    stand-ins from its reference rollout.

    Raises:
        RolloutMismatchError: a clip that does not match its entry.
    """
    out = []
    for entry in rollout.meta["controllers"][1:]:
        meta = entry["motion"]
        clip = load_clip(meta["source"], meta.get("clip"))
        motion, ref = clip.motion, clip.ref
        check_identity(meta, motion, ref, source)
        shipped = policies_dir() / str(entry.get("policy")) / "deltas.npz"
        deltas = load_deltas(shipped) if shipped.is_file() else None
        if deltas is None or abs(deltas.dt_s * fps - 1.0) > 1e-6:
            deltas = stand_in_deltas(motion, ref, DEFAULT_NUM_BINS, fps)
        out.append((motion, ref, deltas))
    return out


def deltas_without(deltas: Deltas, off: set[str]) -> Deltas:
    """``deltas`` with Delta T ("com") and / or Delta v ("velocity") set to zero."""
    fields = {"com": "com_frame", "velocity": "centroidal_vel"}
    unknown = off - set(fields)
    if unknown:
        raise UsageError(f"--off takes com or velocity, got {sorted(unknown)}")
    if not off:
        return deltas
    zeros = {fields[k]: np.zeros_like(getattr(deltas, fields[k])) for k in off}
    return dataclasses.replace(deltas, meta={**deltas.meta, "off": sorted(off)}, **zeros)


def _retarget_outputs(args: argparse.Namespace) -> tuple[Path, Path, Path | None, Path | None]:
    """The ``.npz`` and ``.bvh`` outputs, the video and the still (None when not asked
    for), their suffixes and folders checked before the work."""
    out = Path(args.output)
    npz_path = out if out.suffix == ".npz" else out.with_name(out.name + ".npz")
    video = Path(args.video) if args.video else None
    still = Path(args.still) if args.still else None
    if video is not None and video.suffix.lower() not in VIDEO_SUFFIXES:
        raise UsageError(f"{video}: the video must end in {' or '.join(VIDEO_SUFFIXES)}")
    if still is not None and still.suffix.lower() != ".png":
        raise UsageError(f"{still}: the still must end in .png")
    paths = (npz_path, npz_path.with_suffix(".bvh"), video, still)
    for path in paths:
        if path is not None:
            _writable_dir(path)
    return paths


def cmd_retarget(args: argparse.Namespace) -> int:
    fps = _check_fps(args.fps)
    npz_path, bvh_path, video, still = _retarget_outputs(args)
    rollout, motion, ref, deltas, source, off, more = _retarget_inputs(args, fps)
    weights, params = MMIKWeights(), SolverParams()
    result = retarget(rollout, motion, ref, deltas, weights, params, True, more)
    report = quality_report(result, motion.character)
    meta = {
        "motion": motion_meta(motion, ref),
        "rollout": str(args.rollout),
        "deltas": source,
        "deltas_off": off,
        "weights": vars(weights),
        "solver": vars(params),
        "quality": report,
    }
    full = result_motion(result, motion.character, f"{motion.name}_mmik", str(npz_path))
    bvh_options = {"units_per_m": BVH_UNITS_PER_M[args.bvh_units], "forward": args.bvh_forward}
    writers = {
        npz_path: lambda p: save_npz(p, result, motion.character, meta),
        bvh_path: lambda p: write_bvh(p, full, **bvh_options),
    }
    if video is not None or still is not None:
        from mmik.render import make_renderer, write_video

        renderer = make_renderer(motion, ref, result, reference=args.side_by_side)
        if video is not None:
            writers[video] = lambda p: write_video(p, renderer, fps, progress=True)
        if still is not None:
            import imageio.v2 as imageio

            first = min(len(result.q) - 1, round(args.still_start * fps))
            last = min(len(result.q) - 1, first + round(STILL_SPAN_S * fps))
            picks = np.linspace(first, last, 5).round().astype(int).tolist()
            writers[still] = lambda p: imageio.imwrite(p, renderer.filmstrip(picks))
    written = write_outputs(writers)
    print(json.dumps(report, indent=1))
    print("wrote " + ", ".join(map(str, written)))
    return 0


def resolve_deltas(value: str) -> Path:
    """``--deltas``: a file (any name ending in ``.npz``) or a shipped policy's name (its
    ``deltas.npz``); a name never ends in ``.npz``, so no file shadows it."""
    if value.lower().endswith(".npz"):
        return Path(value)
    path = policies_dir() / value / "deltas.npz"
    if not path.is_file():
        shipped = sorted(p.parent.name for p in policies_dir().glob("*/deltas.npz"))
        raise argparse.ArgumentTypeError(
            f"{value!r} is neither a .npz file nor a shipped policy with deltas "
            f"(shipped: {shipped})"
        )
    return path


def cmd_quality(args: argparse.Namespace) -> int:
    fps = _check_fps(args.fps)
    if (args.rollout is None) == (args.reference is None):
        raise UsageError("give a rollout or --reference CLIP (not both)")
    if args.json:
        _writable_dir(Path(args.json))
    if args.reference is not None:
        if not args.seconds > 0:
            raise UsageError(f"--seconds must be > 0, got {args.seconds}")
        clip = load_clip(args.reference, _clip_settings(args))
        motion, ref = clip.motion, clip.ref
        quality = clip_quality(motion, ref, args.seconds, 1.0 / fps, args.rate)
        report = {"clip": motion.name, "rate": args.rate, **quality}
    else:
        rollout, motion, ref, deltas, source, off, more = _retarget_inputs(args, fps)
        result = retarget(rollout, motion, ref, deltas, progress=True, more_clips=more)
        report = {
            "rollout": str(args.rollout),
            "deltas": source,
            "deltas_off": off,
            **quality_report(result, motion.character),
        }
    text = json.dumps(report, indent=1)
    if args.json:
        with atomic_path(Path(args.json)) as tmp:
            tmp.write_text(text + "\n")
    print(text)
    return 0


def _delta_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--deltas",
        type=resolve_deltas,
        help="deltas .npz from 'mmik delta', or a shipped policy's name (walk)",
    )
    p.add_argument("--no-deltas", action="store_true", help="COM-frame and velocity deltas off")
    p.add_argument(
        "--off", action="append", choices=("com", "velocity"), help="this delta off (repeatable)"
    )


def _clip_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--clip",
        type=json_object,
        default=None,
        help='clip settings as JSON, e.g. \'{"loop": "open"}\' (its sidecar is read too)',
    )


def _clip_settings(args: argparse.Namespace) -> dict | None:
    return getattr(args, "clip", None)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mmik", description=__doc__.split("\n")[0].strip(" `:"))
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("reference", help="write a rollout that follows the reference exactly")
    p.add_argument("motion", help="DeepMimic clip name or motion file")
    p.add_argument("-o", "--output", required=True, help="rollout .npz to write")
    p.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    p.add_argument("--rate", type=float, default=60.0, help="steps per second (default 60)")
    p.add_argument("--hold-stance", action="store_true", help="hold stance feet where they land")
    _clip_option(p)
    p.set_defaults(run=cmd_reference)

    p = sub.add_parser("delta", help="eq. 6-8 deltas from a baseline rollout")
    p.add_argument("baseline", help="baseline rollout .npz (several cycles, flat ground)")
    p.add_argument("-o", "--output", required=True, help="deltas .npz to write")
    p.add_argument("--bins", type=int, default=DEFAULT_NUM_BINS, help="phase bins (default 32)")
    p.add_argument("--fps", type=float, default=DEFAULT_FPS, help="output frame rate (30)")
    p.add_argument("--motion", help="read this clip instead of the one the rollout names")
    p.set_defaults(run=cmd_delta)

    p = sub.add_parser("retarget", help="full-body motion (eq. 9) from an SRB rollout")
    p.add_argument("rollout", help="rollout .npz")
    p.add_argument("-o", "--output", required=True, help="output .npz (the .bvh goes beside it)")
    _delta_options(p)
    p.add_argument("--video", help="also write an .mp4 or .gif")
    p.add_argument("--still", help="also write a .png of 5 frames over 1.2 s")
    p.add_argument("--still-start", type=float, default=0.0, help="the still's first time (s)")
    p.add_argument(
        "--side-by-side", action="store_true", help="video / still: the reference beside it"
    )
    p.add_argument("--fps", type=float, default=DEFAULT_FPS, help="output frame rate (30)")
    p.add_argument("--motion", help="read this clip instead of the one the rollout names")
    p.add_argument("--bvh-units", choices=sorted(BVH_UNITS_PER_M), default="m", help="BVH unit")
    p.add_argument(
        "--bvh-forward",
        choices=BVH_FORWARD_AXES,
        default="+x",
        help="BVH axis the motion's forward (world +x) becomes (+x)",
    )
    p.set_defaults(run=cmd_retarget)

    p = sub.add_parser("quality", help="quality figures of a retarget, or of a clip (the floor)")
    p.add_argument("rollout", nargs="?", help="rollout .npz (retargeted, not written)")
    p.add_argument("--reference", help="score this clip itself instead (name or file)")
    p.add_argument("--seconds", type=float, default=15.0, help="clip playback length (15)")
    p.add_argument("--rate", type=float, default=1.0, help="clip playback speed (1)")
    _clip_option(p)
    _delta_options(p)
    p.add_argument("--fps", type=float, default=DEFAULT_FPS, help="output frame rate (30)")
    p.add_argument("--motion", help="read this clip instead of the one the rollout names")
    p.add_argument("--json", help="also write the figures to this .json")
    p.set_defaults(run=cmd_quality)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``mmik`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except (
        UsageError,
        RolloutFormatError,
        RolloutMismatchError,
        DeltasFormatError,
        MotionFormatError,
        FileNotFoundError,
        ValueError,
    ) as err:
        print(f"mmik: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
