"""Motion clips (DeepMimic JSON, BVH) as pinocchio configurations in the z-up world."""

from srb_env.motion.deepmimic import load_deepmimic_motion
from srb_env.motion.motion import Motion, MotionFormatError

__all__ = ["Motion", "MotionFormatError", "load_deepmimic_motion"]
