"""DeepMimic JSON clips (``pybullet_data/data/motions/humanoid3d_*.txt``).

Format: ``{"Loop": "wrap" | "none", "Frames": [[dt, root pos (3), root quat
w,x,y,z (4), chest (4), neck (4), right hip (4), right knee (1), right ankle
(4), right shoulder (4), right elbow (1), left hip (4), left knee (1), left
ankle (4), left shoulder (4), left elbow (1)], ...]}``, y-up, metres. The joint
order matches the pinocchio model of ``load_deepmimic_humanoid``, so each
frame maps to a configuration by reordering quaternions (w last) and rotating
y-up to z-up (root position rotated; every rotation conjugated).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from srb_env.character.deepmimic_humanoid import DEEPMIMIC_REVOLUTE_SIGN, load_deepmimic_humanoid
from srb_env.errors import MotionFormatError
from srb_env.motion.motion import Motion
from srb_env.spatial import Y_UP_TO_Z_UP, matrix_to_quat_xyzw, quat_wxyz_to_matrix

#: Sizes of the fields after the leading dt: root position, then each joint.
DEEPMIMIC_FIELDS = (3, 4, 4, 4, 4, 1, 4, 4, 1, 4, 1, 4, 4, 1)
DEEPMIMIC_FRAME_WIDTH = 1 + sum(DEEPMIMIC_FIELDS)  # 44
#: Quaternions this close to unit norm are renormalised (the shipped jump clip is
#: off by up to 1.7%); further off is an error.
UNIT_QUAT_TOL = 0.05
CLIP_NAMES = (
    "walk",
    "run",
    "jump",
    "backflip",
    "cartwheel",
    "crawl",
    "dance_a",
    "dance_b",
    "kick",
    "punch",
    "roll",
    "spin",
    "spinkick",
    "getup_facedown",
    "getup_faceup",
)


def is_clip_name(path_or_name: str | Path) -> bool:
    """True for a bare name (no folder, no suffix: ``"walk"``), which always means a
    built-in clip, never a file of that name in the working directory (write
    ``./walk.txt``, or any path with a suffix, for a file)."""
    text = str(path_or_name)
    return "/" not in text and "\\" not in text and not Path(text).suffix


def deepmimic_clip_path(name: str) -> Path:
    """Path of a clip shipped in ``pybullet_data`` (``"walk"`` -> ``humanoid3d_walk.txt``)."""
    import pybullet_data

    if name not in CLIP_NAMES:
        raise ValueError(f"unknown DeepMimic clip {name!r}; choose one of {CLIP_NAMES}")
    return Path(pybullet_data.getDataPath()) / "data" / "motions" / f"humanoid3d_{name}.txt"


def _convert_frame(values: np.ndarray, where: str) -> np.ndarray:
    """One DeepMimic frame (43 values after dt) as a z-up pinocchio configuration."""
    q, i = [], 0
    for k, size in enumerate(DEEPMIMIC_FIELDS):
        chunk = values[i : i + size]
        i += size
        if k == 0:
            q.append(Y_UP_TO_Z_UP @ chunk)
        elif size == 4:
            norm = np.linalg.norm(chunk)
            if abs(norm - 1.0) > UNIT_QUAT_TOL:
                raise MotionFormatError(f"{where}: quaternion {k} has norm {norm:.4f}, not 1")
            rot = Y_UP_TO_Z_UP @ quat_wxyz_to_matrix(chunk / norm) @ Y_UP_TO_Z_UP.T
            q.append(matrix_to_quat_xyzw(rot))
        else:
            q.append(DEEPMIMIC_REVOLUTE_SIGN * chunk)
    return np.concatenate(q)


def load_deepmimic_motion(path: str | Path, name: str | None = None) -> Motion:
    """Read a DeepMimic clip for the DeepMimic humanoid.

    Args:
        path: the JSON file, or the name of a clip shipped in ``pybullet_data``
            (``is_clip_name``).
        name: motion name; defaults to the file stem without ``humanoid3d_``.

    Raises:
        MotionFormatError: unreadable JSON, a missing field, a frame of the wrong
            width, a NaN, a non-unit quaternion, an uneven frame rate or too few frames;
            the message names the file and the frame.
    """
    path = deepmimic_clip_path(str(path)) if is_clip_name(path) else Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MotionFormatError(f"{path}: not a readable DeepMimic JSON file ({err})") from err
    if not isinstance(doc, dict) or "Frames" not in doc:
        raise MotionFormatError(f"{path}: missing the 'Frames' field")
    loop = doc.get("Loop", "none")
    if loop not in ("wrap", "none"):
        raise MotionFormatError(f"{path}: field 'Loop' is {loop!r}; expected 'wrap' or 'none'")
    frames = doc["Frames"]
    if not isinstance(frames, list) or len(frames) < 2:
        raise MotionFormatError(f"{path}: 'Frames' must list at least 2 frames")
    configs, dts = [], []
    for index, frame in enumerate(frames):
        where = f"{path}: frame {index}"
        if not isinstance(frame, list) or len(frame) != DEEPMIMIC_FRAME_WIDTH:
            width = len(frame) if isinstance(frame, list) else type(frame).__name__
            raise MotionFormatError(f"{where} has {width} values; expected {DEEPMIMIC_FRAME_WIDTH}")
        try:
            values = np.asarray(frame, dtype=float)
        except (TypeError, ValueError) as err:
            raise MotionFormatError(f"{where}: non-numeric value ({err})") from err
        if not np.isfinite(values).all():
            column = np.flatnonzero(~np.isfinite(values))[0]
            raise MotionFormatError(f"{where}: NaN or infinite value at column {column}")
        dts.append(values[0])
        configs.append(_convert_frame(values[1:], where))
    # The last frame's dt is unused (nothing follows it).
    dt = np.asarray(dts[:-1])
    if dt.min() <= 0 or np.ptp(dt) > 1e-3 * dt.mean():
        raise MotionFormatError(
            f"{path}: frame times must be equal and > 0 (got {dt.min():.5f} to {dt.max():.5f} s)"
        )
    character = load_deepmimic_humanoid()
    stem = name or path.stem.removeprefix("humanoid3d_")
    return Motion(stem, str(path), character, float(dt.mean()), np.stack(configs), loop == "wrap")
