"""Writing a retargeted motion: ``.npz`` of configurations, BVH, and a video, all or nothing.

The ``.npz`` holds ``q`` (N, nq) pinocchio configurations (z-up world, metres),
``time_s`` (N,), ``iterations`` (N,), ``converged`` (N,) and a JSON ``meta`` (kind and
format version, checked by :mod:`srb_env.npz_file`; frame time, the motion's identity,
the joint names, the settings and the quality figures).
Every output goes to a temporary file beside its destination and all are renamed
only once every one of them has been written, so an error leaves no partial output.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mmik.retarget import RetargetResult
from srb_env.atomic import atomic_path
from srb_env.character import Character
from srb_env.motion import Motion
from srb_env.npz_file import NpzFormatError, write_npz
from srb_env.npz_file import load_npz as read_npz

OUTPUT_KIND = "mmik-output"
OUTPUT_FORMAT_VERSION = 1
VIDEO_SUFFIXES = (".mp4", ".gif")


def result_motion(result: RetargetResult, character: Character, name: str, source: str) -> Motion:
    """The retargeted poses as a (non-looping) ``Motion`` of ``character``."""
    return Motion(name, source, character, result.dt_s, result.q.copy(), False)


def save_npz(
    path: Path, result: RetargetResult, character: Character, meta: dict[str, Any]
) -> None:
    """Write the ``.npz`` described in the module docstring to ``path`` (not atomic: the
    caller's :func:`write_outputs` renames it into place)."""
    model = character.model
    full_meta = {"dt_s": result.dt_s, "joint_names": list(model.names), "nq": model.nq, **meta}
    arrays = {
        "q": result.q,
        "time_s": result.time_s,
        "iterations": result.iterations,
        "converged": result.converged,
    }
    write_npz(path, OUTPUT_KIND, OUTPUT_FORMAT_VERSION, full_meta, arrays)


def load_npz(path: str | Path) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Read a retargeted ``.npz``: (q (N, nq), time_s (N,), meta).

    Raises:
        NpzFormatError: not an MMIK output file, another version, a missing array.
        FileNotFoundError: no such file.
    """
    meta, arrays = read_npz(path, OUTPUT_KIND, OUTPUT_FORMAT_VERSION)
    missing = sorted({"q", "time_s"} - set(arrays))
    if missing:
        raise NpzFormatError(f"{path}: missing field(s) {missing}")
    return arrays["q"], arrays["time_s"], meta


def write_outputs(writers: dict[Path, Callable[[Path], None]]) -> list[Path]:
    """Run each ``writer(tmp_path)``; rename every temporary file onto its path at the end.

    If any writer raises, every temporary file is removed and no destination changes.
    """
    with contextlib.ExitStack() as stack:
        temps = {path: stack.enter_context(atomic_path(path)) for path in writers}
        for path, writer in writers.items():
            writer(temps[path])
    return list(writers)
