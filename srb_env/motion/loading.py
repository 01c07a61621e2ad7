"""``load_motion``: read a clip by file extension or DeepMimic clip name."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from srb_env.motion.bvh import load_bvh_motion
from srb_env.motion.deepmimic import CLIP_NAMES, is_clip_name, load_deepmimic_motion
from srb_env.motion.motion import Motion


def load_motion(path_or_name: str | Path, **kwargs: Any) -> Motion:
    """Read a motion, choosing the reader from the extension.

    ``.bvh`` goes to ``load_bvh_motion``; ``.txt`` and ``.json`` (and a bare clip
    name such as ``"walk"``, one of ``CLIP_NAMES``) go to ``load_deepmimic_motion``.
    A bare name (no folder, no suffix) is always a built-in clip, even when the working
    directory holds a file or folder of that name: files are named with their suffix.
    Keyword arguments are passed on to the reader.

    Raises:
        ValueError: for another extension or an unknown clip name.
    """
    path = Path(path_or_name)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return load_bvh_motion(path, **kwargs)
    if suffix in (".txt", ".json") or (is_clip_name(path_or_name) and path.name in CLIP_NAMES):
        return load_deepmimic_motion(path_or_name, **kwargs)
    raise ValueError(
        f"{path_or_name}: cannot tell the format; expected a file ending in .bvh, .txt or "
        f".json, or a DeepMimic clip name {CLIP_NAMES}"
    )
