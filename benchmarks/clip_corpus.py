"""The clip corpus's reference figures (docs/reference-motion.md's corpus table).

Run: ``PYTHONPATH=. python benchmarks/clip_corpus.py``. Prints one markdown row per
corpus clip (``tests/clip_corpus.py``): frames, loop, stance, flight, the contact
thresholds adapted, the measured turn against the known one, and the warnings.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from srb_env.reference.clip import prepare_clip
from srb_env.reference.clip_settings import ClipSettings
from srb_env.reference.summary import summarize
from tests.clip_corpus import CORPUS


def main() -> None:
    print(
        "| clip | frames | loop | stance L / R | flight (s) | contact thresholds | "
        "turn (deg) | known | kept (deg/cycle) | warnings |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for entry in CORPUS:
        clip = prepare_clip(entry.make(), ClipSettings(**entry.settings), use_cache=False)
        ref, s = clip.ref, summarize(clip.ref)
        p = ref.contact_params
        known = "" if entry.known_turn_deg is None else f"{entry.known_turn_deg:+.1f}"
        unit = "/cycle" if ref.loop else " over the clip"
        print(
            f"| {entry.name} | {ref.num_frames} at {1 / ref.dt_s:.0f} fps | "
            f"{'loop' if ref.loop else 'open'} | {s.stance_fraction['left']:.0%} / "
            f"{s.stance_fraction['right']:.0%} | {s.flight_time_s:.3f} | "
            f"{p.height_threshold_m:.2f} m, {p.speed_threshold_mps:.2f} m/s | "
            f"{ref.turn_deg:+.1f}{unit} | {known} | {np.degrees(ref.cycle_yaw_rad):+.1f} | "
            f"{len(clip.warnings)} |"
        )
        for line in (*clip.messages, *clip.warnings):
            print(f"<!-- {line} -->", file=sys.stderr)


if __name__ == "__main__":
    main()
