"""BVH files below the character and motion layers: the syntax (:mod:`~srb_env.bvh.format`)
and the geometry, axes and units of a file (:mod:`~srb_env.bvh.geometry`). The character
built from a BVH hierarchy is :mod:`srb_env.character.bvh_skeleton`'s, the clip
:mod:`srb_env.motion.bvh`'s. See docs/bvh.md."""

from srb_env.bvh.format import BvhFile, BvhFormatError, BvhJoint, format_bvh, parse_bvh, read_bvh
from srb_env.bvh.geometry import UNIT_CONVENTIONS, UP_AXES, guess_scale

__all__ = [
    "UNIT_CONVENTIONS",
    "UP_AXES",
    "BvhFile",
    "BvhFormatError",
    "BvhJoint",
    "format_bvh",
    "guess_scale",
    "parse_bvh",
    "read_bvh",
]
