"""``srb-ref``: build the reference SRB motion of clips, print their gait numbers, plot them.

Examples::

    srb-ref walk run jump --out-dir out/reference
    srb-ref path/to/clip.bvh --height-threshold 0.04
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path

from srb_env.atomic import NotWritableError, check_writable
from srb_env.motion import MotionFormatError, load_motion
from srb_env.reference import ContactParams, load_reference
from srb_env.reference.plots import plot_reference
from srb_env.reference.summary import format_summary, summarize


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
    defaults = ContactParams()
    for field in fields(ContactParams):
        flag = "--" + field.name.removesuffix("_m").removesuffix("_mps").removesuffix("_s").replace(
            "_", "-"
        )
        parser.add_argument(
            flag,
            dest=field.name,
            type=float,
            default=getattr(defaults, field.name),
            help=f"contact detector: {field.name} (default %(default)s)",
        )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    params = ContactParams(**{f.name: getattr(args, f.name) for f in fields(ContactParams)})
    try:
        check_writable(args.out_dir, "--out-dir")
    except NotWritableError as err:
        print(f"srb-ref: {err}", file=sys.stderr)
        return 2
    for spec in args.motions:
        try:
            motion = load_motion(spec)
            ref = load_reference(motion, params, use_cache=not args.no_cache)
        except (MotionFormatError, FileNotFoundError, NotWritableError, ValueError) as err:
            print(f"srb-ref: {err}", file=sys.stderr)
            return 2
        print(format_summary(ref, summarize(ref)))
        path = plot_reference(ref, args.out_dir / f"{ref.name}.png")
        print(f"  plot: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
