"""Full-body characters as pinocchio models, with named foot contact frames."""

from srb_env.character.builder import LinkSpec, build_model
from srb_env.character.character import Character, FootSpec
from srb_env.character.deepmimic_humanoid import load_deepmimic_humanoid

__all__ = ["Character", "FootSpec", "LinkSpec", "build_model", "load_deepmimic_humanoid"]
