"""Reference SRB motion: the single-rigid-body trajectory a clip asks the simulation to track."""

from srb_env.reference.cache import load_reference
from srb_env.reference.contacts import ContactParams
from srb_env.reference.playback import ReferenceSample, sample_reference
from srb_env.reference.srb_reference import ReferenceSRB, build_reference

__all__ = [
    "ContactParams",
    "ReferenceSRB",
    "ReferenceSample",
    "build_reference",
    "load_reference",
    "sample_reference",
]
