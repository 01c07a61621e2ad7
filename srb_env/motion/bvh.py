"""BVH clips as ``Motion``s of a character built from the file's own hierarchy.

Conversion rules:

- Units: positions times ``scale`` (metres per file unit). When no scale is given
  it is guessed from the rest pose (``guess_scale``).
- Axes: BVH is y-up; every offset and position p becomes C p and every rotation
  R becomes C R C^T with C = ``Y_UP_TO_Z_UP`` (``up_axis="z"`` files are taken as
  they are).
- Rotations: a joint's rotation channels are intrinsic Euler angles in degrees
  applied in the listed order (``euler_to_matrix``); any order, 1 to 3 axes.
- Root position channels replace the matching components of the root OFFSET.
  Position channels of other joints (some exporters write them on every joint)
  must stay at the joint's OFFSET, within ``JOINT_TRANSLATION_TOL`` of the rest
  height; they are then ignored, since the character's joints do not translate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from srb_env.bvh.format import (
    POSITION_CHANNELS,
    ROTATION_CHANNELS,
    BvhFile,
    BvhFormatError,
    euler_to_matrix,
    read_bvh,
)
from srb_env.bvh.geometry import bvh_to_world_rotation, guess_scale, rest_height
from srb_env.character.bvh_skeleton import bvh_character
from srb_env.character.character import Character
from srb_env.motion.motion import Motion
from srb_env.spatial import matrix_to_quat_xyzw

#: Non-root position channels may differ from the OFFSET by this fraction of the
#: rest height.
JOINT_TRANSLATION_TOL = 1e-3


def _check_joint_translations(bvh: BvhFile) -> None:
    """Non-root position channels must hold the joint's OFFSET (module docstring)."""
    tol = JOINT_TRANSLATION_TOL * rest_height(bvh)
    for index, joint in enumerate(bvh.joints[1:], start=1):
        columns = bvh.data[:, bvh.channel_columns(index)]
        for k, channel in enumerate(joint.channels):
            if channel not in POSITION_CHANNELS:
                continue
            error = np.abs(columns[:, k] - joint.offset[POSITION_CHANNELS.index(channel)])
            if error.max() > tol:
                frame = int(np.argmax(error))
                raise BvhFormatError(
                    f"{bvh.source}:{bvh.frame_lines[frame]}: frame {frame}: {joint.name}."
                    f"{channel} moves the joint {error[frame]:g} units off its OFFSET; "
                    "only the root may translate (the character's joints are spherical)"
                )


def bvh_configurations(
    bvh: BvhFile, character: Character, scale: float, up_axis: str = "y"
) -> np.ndarray:
    """(T, nq) configurations of ``character`` (built by ``bvh_character``) for each frame."""
    model, rot = character.model, bvh_to_world_rotation(up_axis)
    q = np.zeros((bvh.num_frames, model.nq))
    for index, joint in enumerate(bvh.joints):
        values = bvh.data[:, bvh.channel_columns(index)]
        if joint.parent is not None and not joint.rotation_axes:
            continue  # a fixed link
        idx_q = model.joints[model.getJointId(joint.name)].idx_q
        angles = values[:, [k for k, c in enumerate(joint.channels) if c in ROTATION_CHANNELS]]
        local = rot @ euler_to_matrix(angles, joint.rotation_axes) @ rot.T
        if joint.parent is None:
            position = np.tile(joint.offset, (bvh.num_frames, 1))
            for k, channel in enumerate(joint.channels):
                if channel in POSITION_CHANNELS:
                    position[:, POSITION_CHANNELS.index(channel)] = values[:, k]
            q[:, idx_q : idx_q + 3] = scale * position @ rot.T
            idx_q += 3
        q[:, idx_q : idx_q + 4] = matrix_to_quat_xyzw(local)
    return q


def resample(model: pin.Model, q: np.ndarray, dt_s: float, target_fps: float) -> np.ndarray:
    """Configurations at ``target_fps`` over the same time span (the last frame may be dropped).

    Each new frame interpolates its two neighbours with ``pin.interpolate`` (geodesic
    on the configuration manifold: linear in position, slerp in rotation).

    Args:
        q: (T, nq) configurations ``dt_s`` seconds apart.

    Returns:
        (T', nq) configurations ``1 / target_fps`` seconds apart, starting at frame 0.
    """
    if not (np.isfinite(target_fps) and target_fps > 0):
        raise ValueError(f"target_fps {target_fps} must be > 0")
    duration = (len(q) - 1) * dt_s
    count = int(np.floor(duration * target_fps + 1e-9)) + 1
    out = np.empty((count, q.shape[1]))
    for k in range(count):
        position = k / target_fps / dt_s
        i = min(int(np.floor(position)), len(q) - 2)
        out[k] = pin.interpolate(model, q[i], q[i + 1], position - i)
    return out


def load_bvh_motion(
    path: str | Path,
    *,
    scale: float | None = None,
    target_fps: float | None = None,
    total_mass_kg: float = 70.0,
    foot_joints: dict[str, tuple[str, str | None]] | None = None,
    name: str | None = None,
    up_axis: str = "y",
) -> Motion:
    """Read a BVH clip and build its character.

    Args:
        path: the ``.bvh`` file.
        scale: metres per file unit; None guesses it (``guess_scale``).
        target_fps: resample to this frame rate (``resample``); None keeps the file's.
        total_mass_kg: body mass of the character.
        foot_joints: per side ``(ankle joint, toe joint or None)`` names, overriding the
            detection by name (see ``bvh_character``).
        name: motion and character name; defaults to the file stem.
        up_axis: "y" (standard BVH) or "z".

    Returns:
        A non-looping ``Motion`` in the z-up world.

    Raises:
        BvhFormatError: a malformed file (see ``parse_bvh``), or non-root joints that
            translate; the message names the file and the line.
        ValueError: unknown foot joints, no foot found, a bad scale or mass.
    """
    bvh = read_bvh(path)
    if bvh.num_frames < 2:
        raise BvhFormatError(f"{bvh.source}:{bvh.frame_lines[0]}: a motion needs 2 frames, got 1")
    _check_joint_translations(bvh)
    if scale is None:
        scale = guess_scale(bvh, up_axis)
    stem = name or Path(path).stem
    character = bvh_character(
        bvh,
        scale,
        total_mass_kg=total_mass_kg,
        foot_joints=foot_joints,
        up_axis=up_axis,
        name=stem,
    )
    q = bvh_configurations(bvh, character, scale, up_axis)
    dt_s = bvh.frame_time_s
    if target_fps is not None:
        q, dt_s = resample(character.model, q, dt_s, target_fps), 1.0 / target_fps
    return Motion(stem, str(path), character, dt_s, q, loop=False)
