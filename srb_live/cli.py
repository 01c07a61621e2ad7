"""``srb-live``: serve the live page and run until Ctrl-C.

srb-live                                  # http://127.0.0.1:8080, walk_steer on flat ground
srb-live --controller run --terrain stairs --port 8090
srb-live --host 0.0.0.0                   # reachable from other machines (no authentication)
"""

from __future__ import annotations

import argparse
import sys
import time

from srb_live.session import TERRAINS, LiveInputError, live_controllers


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="srb-live", description=__doc__.split("\n")[0].strip())
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="port (8080; 0: a free one)")
    parser.add_argument("--controller", default="walk_steer", help=f"one of {live_controllers()}")
    parser.add_argument("--terrain", default="flat", choices=sorted(TERRAINS))
    parser.add_argument(
        "--seconds", type=float, default=None, help="stop after this many seconds (default: never)"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``srb-live`` console script; returns the exit status."""
    args = build_parser().parse_args(argv)
    if not 0 <= args.port <= 65535:
        print(f"srb-live: error: --port {args.port}: give 0 to 65535", file=sys.stderr)
        return 2
    from srb_live.app import LiveApp  # viser and the env load here, after the arguments

    try:
        app = LiveApp(args.host, args.port, args.controller, args.terrain)
    except (LiveInputError, OSError) as err:
        print(f"srb-live: error: {err}", file=sys.stderr)
        return 2
    app.start()
    print(f"srb-live: open {app.url} (Ctrl-C stops)", flush=True)
    try:
        deadline = None if args.seconds is None else time.monotonic() + args.seconds
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
