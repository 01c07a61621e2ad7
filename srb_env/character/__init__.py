"""Full-body characters as pinocchio models, with named foot contact frames."""

from srb_env.character.anthropometry import DE_LEVA_MALE, Segment
from srb_env.character.builder import LinkSpec, build_model
from srb_env.character.bvh_skeleton import bvh_character
from srb_env.character.character import Character, FootSpec
from srb_env.character.deepmimic_humanoid import load_deepmimic_humanoid

__all__ = [
    "DE_LEVA_MALE",
    "Character",
    "FootSpec",
    "LinkSpec",
    "Segment",
    "build_model",
    "bvh_character",
    "load_deepmimic_humanoid",
]
