"""Collision shapes of a character's bodies: spheres, capsules and boxes fixed to its joints.

Used for ground penetration (``mmik.quality``) and the shaded render (``mmik.shaded``).
The DeepMimic humanoid's come from its URDF's ``<collision>`` elements (lengths times
``URDF_LENGTH_SCALE``, axes turned to z-up as the model is built). Any other character
(a BVH skeleton) gets one capsule per bone, joint to child joint (or to its link's
farthest frame), of radius ``BONE_RADIUS_SHARE`` times the bone's length, clipped to
``BONE_RADIUS_RANGE_M``.

A shape's placement is in its joint's frame; a capsule's axis is the shape's local z,
``half_length_m`` the half length of its cylinder (the caps add the radius).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from srb_env.character import Character
from srb_env.character.deepmimic_humanoid import URDF_LENGTH_SCALE
from srb_env.spatial import Y_UP_TO_Z_UP

SHAPE_KINDS = ("sphere", "capsule", "box")
#: Bone capsules of skeletons without collision geometry: radius over bone length.
BONE_RADIUS_SHARE = 0.12
BONE_RADIUS_RANGE_M = (0.02, 0.07)
#: Points along a capsule's axis where its lowest point is sampled.
CAPSULE_SAMPLES = 5


@dataclass(frozen=True)
class Shape:
    """One collision shape.

    Attributes:
        kind: "sphere", "capsule" or "box".
        joint_id: pinocchio joint the shape is fixed to.
        placement: shape frame in the joint frame (capsule axis: local z).
        radius_m: sphere or capsule radius (0 for a box).
        half_length_m: capsule cylinder half length (0 otherwise).
        half_extents_m: (3,) box half sizes (zeros otherwise).
        body: name of the body it belongs to.
    """

    kind: str
    joint_id: int
    placement: pin.SE3
    radius_m: float
    half_length_m: float
    half_extents_m: np.ndarray
    body: str


def _floats(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


def urdf_shapes(model: pin.Model, urdf_path: Path) -> tuple[Shape, ...]:
    """Shapes from a URDF's collision elements, for a model built from it (module docstring).

    Raises:
        ValueError: a collision shape other than sphere, capsule or box, or a link the
            model lacks (the file is named).
    """
    root = ET.fromstring(urdf_path.read_bytes().replace(b"\x00", b""))
    rot = Y_UP_TO_Z_UP
    shapes = []
    for link in root.findall("link"):
        name = link.get("name")
        for collision in link.findall("collision"):
            if not model.existFrame(name):
                raise ValueError(f"{urdf_path}: link {name!r} has no frame in the model")
            frame = model.frames[model.getFrameId(name)]
            origin = collision.find("origin")
            centre = rot @ _floats(origin.get("xyz")) * URDF_LENGTH_SCALE
            shape_rot = rot @ pin.rpy.rpyToMatrix(*_floats(origin.get("rpy")))
            placement = frame.placement * pin.SE3(shape_rot, centre)
            geometry = collision.find("geometry")[0]
            radius = float(geometry.get("radius", 0.0)) * URDF_LENGTH_SCALE
            half_length, half_extents = 0.0, np.zeros(3)
            if geometry.tag == "capsule":
                half_length = 0.5 * float(geometry.get("length")) * URDF_LENGTH_SCALE
            elif geometry.tag == "box":
                half_extents = 0.5 * _floats(geometry.get("size")) * URDF_LENGTH_SCALE
            elif geometry.tag != "sphere":
                raise ValueError(f"{urdf_path}: link {name!r}: unsupported <{geometry.tag}>")
            shapes.append(
                Shape(
                    geometry.tag,
                    int(frame.parentJoint),
                    placement,
                    radius,
                    half_length,
                    half_extents,
                    name,
                )
            )
    return tuple(shapes)


def _capsule_between(joint_id: int, a: np.ndarray, b: np.ndarray, body: str) -> Shape | None:
    """A bone capsule from ``a`` to ``b`` (joint frame), or None for a zero-length bone."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    if length < 1e-6:
        return None
    z = axis / length
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    rotation = np.column_stack([x, np.cross(z, x), z])
    radius = float(np.clip(BONE_RADIUS_SHARE * length, *BONE_RADIUS_RANGE_M))
    return Shape(
        "capsule",
        joint_id,
        pin.SE3(rotation, 0.5 * (a + b)),
        radius,
        0.5 * length,
        np.zeros(3),
        body,
    )


def skeleton_shapes(model: pin.Model) -> tuple[Shape, ...]:
    """One capsule per bone: joint to each child joint, or to the link's farthest frame."""
    shapes = []
    for j in range(1, model.njoints):
        ends = [
            model.jointPlacements[c].translation
            for c in range(2, model.njoints)
            if model.parents[c] == j
        ]
        if not ends:
            points = [f.placement.translation for f in model.frames if f.parentJoint == j]
            points = [p for p in points if np.linalg.norm(p) > 1e-6]
            ends = [max(points, key=np.linalg.norm)] if points else []
        for end in ends:
            shape = _capsule_between(j, np.zeros(3), np.asarray(end), model.names[j])
            if shape is not None:
                shapes.append(shape)
    return tuple(shapes)


def body_shapes(character: Character) -> tuple[Shape, ...]:
    """The character's collision shapes (module docstring)."""
    source = Path(character.source)
    if source.suffix == ".urdf" and source.is_file():
        return urdf_shapes(character.model, source)
    return skeleton_shapes(character.model)


def shape_world(shape: Shape, data: pin.Data) -> pin.SE3:
    """World placement of ``shape`` from ``data``'s forward kinematics (``oMi``)."""
    return data.oMi[shape.joint_id] * shape.placement


def shape_levers(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Points fixed to a shape's joint whose heights, each lowered by its drop in world z,
    bound the shape from below in any pose.

    A sphere: its centre, dropped by the radius; a capsule: ``CAPSULE_SAMPLES`` points
    along its axis, each dropped by the radius (so a capsule lying on a bump is sampled
    along its length); a box: its 8 corners, not dropped.

    Returns:
        (S, 3) points in the joint frame (m) and (S,) drops (m).
    """
    place = shape.placement
    if shape.kind == "sphere":
        local = np.zeros((1, 3))
    elif shape.kind == "capsule":
        local = np.zeros((CAPSULE_SAMPLES, 3))
        local[:, 2] = np.linspace(-shape.half_length_m, shape.half_length_m, CAPSULE_SAMPLES)
    else:
        signs = np.array([[(c >> i) & 1 for i in range(3)] for c in range(8)]) * 2 - 1
        local = signs * shape.half_extents_m
    levers = local @ place.rotation.T + place.translation
    return levers, np.full(len(levers), shape.radius_m)


def lowest_points(shapes: tuple[Shape, ...], data: pin.Data) -> np.ndarray:
    """(P, 3) world points whose heights bound each shape from below, at ``data``'s pose
    (``shape_levers`` placed by the joints and dropped)."""
    out = []
    for shape in shapes:
        levers, drops = shape_levers(shape)
        joint = data.oMi[shape.joint_id]
        world = levers @ joint.rotation.T + joint.translation
        world[:, 2] -= drops
        out.append(world)
    return np.concatenate(out) if out else np.zeros((0, 3))
