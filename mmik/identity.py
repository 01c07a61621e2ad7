"""Which clip and character a rollout was made with, and the checks that they match.

A rollout's ``meta["motion"]`` names the reference motion it tracked: ``name``,
``source`` (the file the clip was read from), ``reference_key`` (the hash of the
reference SRB's inputs, ``ReferenceSRB.key``) and ``character`` (``Character.name``).
MMIK reads the clip again, rebuilds its reference and refuses a rollout whose key or
character differ: a full body retargeted onto another clip's poses would look
plausible and be wrong.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB
from srb_env.reference.clip import load_clip
from srb_env.rollout_file import Rollout

#: Entries of ``meta["motion"]`` that MMIK needs.
MOTION_META_KEYS = ("name", "source", "reference_key", "character")


class RolloutMismatchError(ValueError):
    """A rollout (or deltas file) made with another character or reference motion."""


def rollout_motion_meta(rollout: Rollout, source: str) -> dict[str, Any]:
    """``rollout.meta["motion"]``, checked to hold ``MOTION_META_KEYS``.

    Raises:
        RolloutMismatchError: an entry is missing (the rollout cannot be matched).
    """
    meta = rollout.meta.get("motion")
    if not isinstance(meta, dict):
        raise RolloutMismatchError(f"{source}: meta['motion'] is not a mapping: {meta!r}")
    missing = [k for k in MOTION_META_KEYS if k not in meta]
    if missing:
        raise RolloutMismatchError(
            f"{source}: meta['motion'] lacks {missing}; cannot tell which clip and character "
            "the rollout was made with"
        )
    return meta


def check_identity(
    meta: dict[str, Any], motion: Motion, ref: ReferenceSRB, source: str, what: str = "rollout"
) -> None:
    """Raise unless ``meta`` (a ``motion_meta`` dict) names ``motion``'s character and reference.

    Raises:
        RolloutMismatchError: another character, or another reference (clip, contact
            parameters or character geometry differ); the message names both.
    """
    if meta.get("character") != motion.character.name:
        raise RolloutMismatchError(
            f"{source}: the {what} was made with character {meta.get('character')!r}, but the "
            f"motion {motion.name!r} ({motion.source}) is for {motion.character.name!r}"
        )
    if meta.get("reference_key") != ref.key:
        raise RolloutMismatchError(
            f"{source}: the {what} tracked reference {meta.get('name')!r} with key "
            f"{meta.get('reference_key')!r}, but {motion.name!r} ({motion.source}) gives key "
            f"{ref.key!r}: another clip, character or contact parameters"
        )


def load_rollout_motion(
    rollout: Rollout, source: str, motion: str | Path | None = None
) -> tuple[Motion, ReferenceSRB]:
    """Read the clip a rollout names (or ``motion``, a clip name or file) and check it.

    Returns:
        The motion and its reference SRB, matching the rollout.

    Raises:
        RolloutMismatchError: meta incomplete, or the clip does not match the rollout.
    """
    meta = rollout_motion_meta(rollout, source)
    where = motion if motion is not None else meta["source"]
    # The clip as the rollout used it: its recorded settings (trim, loop, contacts...).
    clip = load_clip(where, meta.get("clip") or None)
    check_identity(meta, clip.motion, clip.ref, source)
    return clip.motion, clip.ref
