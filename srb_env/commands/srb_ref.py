"""``srb-ref``: build the reference SRB motion of clips, print their gait numbers, plot them.

Examples::

    srb-ref walk run jump --out-dir out/reference
    srb-ref path/to/clip.bvh --height-threshold 0.08 --loop open
    srb-ref path/to/clip.bvh --clip '{"trim_start": 10, "turn": "straighten"}'

Each flag is a clip setting (``srb_env.reference.clip_settings.ClipSettings``); a clip
file's sidecar (``clip.clip.json``) is read first, ``--clip`` and the flags override it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from srb_env.atomic import NotWritableError, check_writable
from srb_env.fields import json_object
from srb_env.motion import MotionFormatError
from srb_env.reference.clip import load_clip
from srb_env.reference.clip_settings import LOOP_CHOICES, TURN_CHOICES
from srb_env.reference.plots import plot_reference
from srb_env.reference.summary import format_summary, summarize

#: Flags that set one clip setting: (flag, setting, type, choices).
_FLAGS = (
    ("--height-threshold", "height_threshold_m", float, None),
    ("--speed-threshold", "speed_threshold_mps", float, None),
    ("--min-duration", "min_duration_s", float, None),
    ("--scale", "scale", float, None),
    ("--trim-start", "trim_start", int, None),
    ("--trim-end", "trim_end", int, None),
    ("--loop", "loop", str, LOOP_CHOICES),
    ("--turn", "turn", str, TURN_CHOICES),
    ("--min-turn", "min_turn_deg", float, None),
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srb-ref", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "motions",
        nargs="+",
        help="DeepMimic clip names (walk, run, jump, ...; a bare name is always the built-in "
        "clip) or files, named with their suffix (.txt/.json/.bvh)",
    )
    parser.add_argument(
        "--out-dir", type=Path, default=Path("out/reference"), help="where plots go"
    )
    parser.add_argument(
        "--no-cache", action="store_true", help="rebuild instead of reading the cache"
    )
    parser.add_argument(
        "--clip", type=json_object, default={}, help="clip settings as a JSON object"
    )
    for flag, name, kind, choices in _FLAGS:
        parser.add_argument(
            flag, dest=name, type=kind, choices=choices, default=None, help=f"clip setting {name}"
        )
    return parser


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    flags = {name: getattr(args, name) for _, name, _, _ in _FLAGS}
    return {**args.clip, **{k: v for k, v in flags.items() if v is not None}}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        check_writable(args.out_dir, "--out-dir")
    except NotWritableError as err:
        print(f"srb-ref: {err}", file=sys.stderr)
        return 2
    for spec in args.motions:
        try:
            clip = load_clip(spec, _settings(args), use_cache=not args.no_cache)
        except (MotionFormatError, FileNotFoundError, NotWritableError, ValueError) as err:
            print(f"srb-ref: {err}", file=sys.stderr)
            return 2
        for line in clip.messages:
            print(f"  {line}")
        for line in clip.warnings:
            print(f"  warning: {line}")
        print(format_summary(clip.ref, summarize(clip.ref)))
        path = plot_reference(clip.ref, args.out_dir / f"{clip.ref.name}.png")
        print(f"  plot: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
