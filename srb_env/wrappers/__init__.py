"""Gymnasium wrappers around the SRBTrack envs."""

from srb_env.wrappers.rollout_recorder import RolloutRecorder

__all__ = ["RolloutRecorder"]
