"""Gymnasium environments of srb_env (registered when ``srb_env`` is imported).

``SRBTrackEnv`` is imported lazily so that ``import srb_env`` stays light.
"""

from __future__ import annotations

from typing import Any

from srb_env.envs.registration import ANY_MOTION_ID, REGISTERED, register_envs

__all__ = ["ANY_MOTION_ID", "REGISTERED", "SRBTrackEnv", "register_envs"]


def __getattr__(name: str) -> Any:
    if name == "SRBTrackEnv":
        from srb_env.envs.srb_track import SRBTrackEnv

        return SRBTrackEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
