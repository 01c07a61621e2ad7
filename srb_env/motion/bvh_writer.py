"""Write a ``Motion`` as a BVH file (y-up), for any character built on pinocchio joints.

The hierarchy comes from the pinocchio model: one BVH joint per pinocchio joint
(names kept), its OFFSET the joint placement's translation. The free-flyer root
gets 6 channels (positions, then rotations), every other joint 3 rotation channels
in ``rotation_order``, hinges (DeepMimic's knees and elbows) included: Blender's
BVH importer refuses joints with fewer (checked with Blender 3.4).
Rotations are the joints' local rotations (placement rotation times joint
rotation), so poses are kept even where a placement is rotated. Links merged
into a joint (fixed joints) have no BVH joint of their own; a joint without
children gets an End Site at the farthest frame on its link (a toe contact, a
wrist) or, when there is none, at twice the link's COM offset.

Axes go back from the z-up world to y-up (p -> C^T p, R -> C^T R C with C =
``Y_UP_TO_Z_UP``), so the world's +x (the clips' forward) becomes the file's +x,
z-up becomes y-up and the world's +y (left) the file's -z. ``forward`` turns the
motion about the vertical first so that the world's +x lands on another horizontal
file axis ("+z" for tools that expect a character walking along +z); only the root's
position and rotation change. Lengths are written in ``units_per_m`` file units per
metre (100 for centimetres). The rest pose (every rotation channel zero) is the
model's zero configuration: for the DeepMimic humanoid a T-less standing pose, arms
down, facing the file's forward axis (docs/bvh.md). The file is written atomically
(``srb_env.atomic``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from srb_env.atomic import atomic_path
from srb_env.bvh.format import (
    POSITION_CHANNELS,
    ROTATION_CHANNELS,
    BvhFile,
    BvhJoint,
    format_bvh,
    matrix_to_euler,
)
from srb_env.motion.motion import Motion
from srb_env.spatial import Y_UP_TO_Z_UP, yaw_matrix

_REVOLUTE_AXIS = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
#: ``forward`` choices: the file axis the world's +x becomes, and the turn about the
#: world's z (rad) that takes it there (the file's +z is the world's -y).
BVH_FORWARD_AXES = ("+x", "+z", "-x", "-z")
_FORWARD_YAW_RAD = {"+x": 0.0, "+z": -np.pi / 2, "-x": np.pi, "-z": np.pi / 2}


def _end_site(model: pin.Model, joint_id: int) -> np.ndarray | None:
    """End point of a leaf joint's link in its frame, metres z-up (module docstring)."""
    points = [f.placement.translation for f in model.frames if f.parentJoint == joint_id]
    points = [p for p in points if np.linalg.norm(p) > 1e-9]
    if points:
        return max(points, key=np.linalg.norm)
    lever = model.inertias[joint_id].lever
    return 2 * lever if np.linalg.norm(lever) > 1e-9 else None


def _depth_first(model: pin.Model) -> list[int]:
    """Joint ids 1.. in depth-first order (BVH order), children in id order."""
    out: list[int] = []
    stack = [1]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(
            sorted((c for c in range(2, model.njoints) if model.parents[c] == j), reverse=True)
        )
    return out


def motion_to_bvh(
    motion: Motion,
    *,
    rotation_order: str = "ZYX",
    units_per_m: float = 1.0,
    forward: str = "+x",
) -> BvhFile:
    """The BVH hierarchy and channel data of ``motion`` (see the module docstring).

    Args:
        motion: any motion whose model has a free-flyer root and spherical or
            revolute (RX, RY, RZ) joints.
        rotation_order: Euler axes of the 3-channel rotations in channel order,
            e.g. "ZYX" or "ZXY".
        units_per_m: file units per metre (1 for metres, 100 for centimetres).
        forward: the file axis the world's +x becomes (``BVH_FORWARD_AXES``).

    Raises:
        ValueError: on another joint type, a root that is not a free flyer, or a
            bad rotation order, unit or forward axis.
    """
    order = rotation_order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"rotation_order {rotation_order!r} must name X, Y and Z once each")
    if not (np.isfinite(units_per_m) and units_per_m > 0):
        raise ValueError(f"units_per_m {units_per_m} must be > 0")
    if forward not in _FORWARD_YAW_RAD:
        raise ValueError(f"forward {forward!r} must be one of {BVH_FORWARD_AXES}")
    model = motion.character.model
    data = model.createData()
    rot = Y_UP_TO_Z_UP
    turn = yaw_matrix(_FORWARD_YAW_RAD[forward])
    count = len(motion.q)
    local_rot = np.empty((model.njoints, count, 3, 3))
    root_pos = np.empty((count, 3))
    for frame, q in enumerate(motion.q):
        pin.forwardKinematics(model, data, q)
        for j in range(1, model.njoints):
            local_rot[j, frame] = rot.T @ data.liMi[j].rotation @ rot
        local_rot[1, frame] = rot.T @ turn @ data.liMi[1].rotation @ rot
        root_pos[frame] = rot.T @ turn @ data.liMi[1].translation * units_per_m
    ord_channels = tuple(ROTATION_CHANNELS["XYZ".index(a)] for a in order)
    joints: list[BvhJoint] = []
    columns: list[np.ndarray] = []
    has_child = {int(model.parents[j]) for j in range(2, model.njoints)}
    order_ids = _depth_first(model)
    for j in order_ids:
        kind = model.joints[j].shortname()
        parent = int(model.parents[j])
        placement = model.jointPlacements[j]
        if (j == 1) != (kind == "JointModelFreeFlyer") or (j > 1 and parent == 0):
            raise ValueError(
                f"{motion.source}: joint {model.names[j]!r} ({kind}): BVH needs one free-flyer "
                "root joint with every other joint below it"
            )
        if kind == "JointModelFreeFlyer":
            channels = POSITION_CHANNELS + ord_channels
            columns += [root_pos, matrix_to_euler(local_rot[j], order)]
        elif kind in _REVOLUTE_AXIS or kind == "JointModelSpherical":
            # Three channels for hinges too: Blender's importer rejects 1-channel joints.
            channels = ord_channels
            columns.append(matrix_to_euler(local_rot[j], order))
        else:
            raise ValueError(f"{motion.source}: joint {model.names[j]!r}: {kind} has no BVH form")
        end = None if j in has_child else _end_site(model, j)
        joints.append(
            BvhJoint(
                name=model.names[j],
                parent=None if j == 1 else order_ids.index(parent),
                offset=rot.T @ placement.translation * units_per_m,
                channels=channels,
                end_site=None if end is None else rot.T @ end * units_per_m,
                line=0,
            )
        )
    return BvhFile(
        source=motion.source,
        joints=tuple(joints),
        frame_time_s=motion.dt_s,
        data=np.concatenate(columns, axis=1),
        frame_lines=np.arange(count),
    )


def write_bvh(
    path: str | Path,
    motion: Motion,
    *,
    rotation_order: str = "ZYX",
    units_per_m: float = 1.0,
    forward: str = "+x",
) -> Path:
    """Write ``motion`` to ``path`` as BVH, atomically (see ``motion_to_bvh`` for the options).

    Returns:
        The path written.
    """
    path = Path(path)
    bvh = motion_to_bvh(
        motion, rotation_order=rotation_order, units_per_m=units_per_m, forward=forward
    )
    text = format_bvh(bvh)
    with atomic_path(path) as tmp, tmp.open("w", newline="\n") as file:
        file.write(text)
    return path
