"""The clip corpus: the clips whose references the tests check and docs/reference-motion.md
tabulates (``benchmarks/clip_corpus.py`` prints the table).

Recorded clips: the DeepMimic walk, run and jump, and CMU 131_02 (tests/data/README.md).
Synthetic ones are made from them by documented, exact transforms, so each has a known
property to check:

* turning: a loop turned progressively about the vertical
  (``srb_env.motion.transform.turn_progressively``) by a known angle a cycle; its known
  turn is that angle plus the clip's own measured turn (walk +1.3, run -8.5 deg a cycle);
* curved: the open CMU take turned at a known rate (deg/s) over the whole take;
* rising floor: the CMU take with its root raised linearly by 8 cm over the take (the
  floor rises under the feet, as in a take the issue reports);
* floating feet: the CMU take raised by 6 cm (its feet never reach z = 0).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srb_env.motion import Motion, load_motion
from srb_env.motion.transform import turn_progressively

DATA = Path(__file__).resolve().parent / "data"
CMU_131_02 = DATA / "cmu_131_02_start_walk_stop.bvh"


@dataclass(frozen=True)
class CorpusClip:
    """One corpus clip.

    Attributes:
        name: its name in the table.
        make: builds the motion.
        walk: a walk (no flight allowed).
        known_turn_deg: the known turn (per cycle for a loop, over the clip for an open
            clip played open), or None.
        settings: clip settings it is prepared with.
    """

    name: str
    make: Callable[[], Motion]
    walk: bool
    known_turn_deg: float | None = None
    settings: dict = dataclasses.field(default_factory=dict)


def _turned(clip: str, deg_per_cycle: float) -> Callable[[], Motion]:
    def make() -> Motion:
        motion = load_motion(clip)
        rate = np.radians(deg_per_cycle) / motion.duration_s
        return turn_progressively(motion, rate, name=f"{clip}-turn{deg_per_cycle:+.0f}")

    return make


def _cmu(rate_degps: float = 0.0, rise_m: float = 0.0, lift_m: float = 0.0) -> Motion:
    motion = load_motion(CMU_131_02)
    if rate_degps:
        motion = turn_progressively(motion, np.radians(rate_degps), name=f"{motion.name}-curved")
    if rise_m or lift_m:
        q = np.array(motion.q)
        q[:, 2] += lift_m + rise_m * np.linspace(0.0, 1.0, len(q))
        suffix = "rising" if rise_m else "raised"
        motion = dataclasses.replace(motion, q=q, name=f"{motion.name}-{suffix}")
    return motion


#: CMU 131_02's own turn over the take (deg), measured.
CMU_OWN_TURN_DEG = 61.8
#: The curved variant's added rate (deg/s).
CURVE_RATE_DEGPS = 10.0

CORPUS = (
    CorpusClip("walk", lambda: load_motion("walk"), walk=True, known_turn_deg=1.3),
    CorpusClip("run", lambda: load_motion("run"), walk=False, known_turn_deg=-8.5),
    CorpusClip("jump", lambda: load_motion("jump"), walk=False, known_turn_deg=-6.5),
    CorpusClip("walk-turn+50", _turned("walk", 50.0), walk=True, known_turn_deg=51.3),
    CorpusClip("walk-turn-35", _turned("walk", -35.0), walk=True, known_turn_deg=-33.7),
    CorpusClip("run-turn-40", _turned("run", -40.0), walk=False, known_turn_deg=-48.5),
    CorpusClip("cmu_131_02 (cycle)", _cmu, walk=True),
    CorpusClip(
        "cmu_131_02 (open)",
        _cmu,
        walk=True,
        known_turn_deg=CMU_OWN_TURN_DEG,
        settings={"loop": "open"},
    ),
    CorpusClip(
        "cmu_131_02-curved (open)",
        lambda: _cmu(rate_degps=CURVE_RATE_DEGPS),
        walk=True,
        known_turn_deg=CMU_OWN_TURN_DEG + CURVE_RATE_DEGPS * 10.383,
        settings={"loop": "open"},
    ),
    CorpusClip(
        "cmu_131_02-rising (open)", lambda: _cmu(rise_m=0.08), walk=True, settings={"loop": "open"}
    ),
    CorpusClip("cmu_131_02-raised (cycle)", lambda: _cmu(lift_m=0.06), walk=True),
)
