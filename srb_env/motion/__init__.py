"""Motion clips (DeepMimic JSON, BVH) as pinocchio configurations in the z-up world."""

from srb_env.bvh.format import BvhFile, BvhFormatError, BvhJoint, parse_bvh, read_bvh
from srb_env.bvh.geometry import guess_scale
from srb_env.errors import MotionFormatError
from srb_env.motion.bvh import load_bvh_motion
from srb_env.motion.bvh_writer import motion_to_bvh, write_bvh
from srb_env.motion.deepmimic import load_deepmimic_motion
from srb_env.motion.loading import load_motion
from srb_env.motion.motion import Motion

__all__ = [
    "BvhFile",
    "BvhFormatError",
    "BvhJoint",
    "Motion",
    "MotionFormatError",
    "guess_scale",
    "load_bvh_motion",
    "load_deepmimic_motion",
    "load_motion",
    "motion_to_bvh",
    "parse_bvh",
    "read_bvh",
    "write_bvh",
]
