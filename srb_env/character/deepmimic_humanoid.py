"""The DeepMimic humanoid (15 bodies, 45 kg) from the URDF that ``pybullet_data`` ships.

The file is not usable as it stands: it is y-up, its lengths are 4x the real
ones (pybullet loads it with ``globalScaling=0.25``), its inertia tensors are
0.1 placeholders, and it uses the non-standard joint type ``spherical``. We read
it with the standard library's XML parser and build the pinocchio model in code:
lengths times 0.25, axes rotated to the project's z-up frame, each link's
inertia computed from its collision shape and mass (uniform density), knees and
elbows as revolute joints about the URDF's local z (our -y, so the angle sign
flips; see ``DEEPMIMIC_REVOLUTE_SIGN``).
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from srb_env.character.builder import LinkSpec, build_model
from srb_env.character.character import Character, FootSpec
from srb_env.character.shapes import box_inertia, capsule_inertia, sphere_inertia
from srb_env.spatial import Y_UP_TO_Z_UP

URDF_LENGTH_SCALE = 0.25
#: The URDF's revolute axis (0, 0, 1) becomes (0, -1, 0) in z-up: a pinocchio RY
#: joint turns by minus the DeepMimic angle.
DEEPMIMIC_REVOLUTE_SIGN = -1.0
_JOINT_KIND = {"spherical": "spherical", "revolute": "revolute_y", "fixed": "fixed"}


def deepmimic_urdf_path() -> Path:
    """Path of ``humanoid/humanoid.urdf`` inside the installed ``pybullet_data``."""
    import pybullet_data

    path = Path(pybullet_data.getDataPath()) / "humanoid" / "humanoid.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: is the 'pybullet' package installed?")
    return path


def _vec(text: str | None) -> np.ndarray:
    return np.array([float(v) for v in (text or "0 0 0").split()])


def _rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _shape_inertia(geometry: ET.Element, mass_kg: float, scale: float, path: Path) -> np.ndarray:
    shape = geometry[0]
    if shape.tag == "sphere":
        return sphere_inertia(mass_kg, float(shape.get("radius")) * scale)
    if shape.tag == "capsule":
        return capsule_inertia(
            mass_kg, float(shape.get("radius")) * scale, float(shape.get("length")) * scale
        )
    if shape.tag == "box":
        return box_inertia(mass_kg, _vec(shape.get("size")) * scale)
    raise ValueError(f"{path}: unsupported collision shape <{shape.tag}>")


def _link_spec(
    link: ET.Element, joint: ET.Element | None, path: Path, scale: float
) -> tuple[LinkSpec, np.ndarray | None]:
    """One URDF link, converted; also the foot box (centre, size) in metres if it has one."""
    name = link.get("name")
    mass_kg = float(link.find("inertial/mass").get("value"))
    collision = link.find("collision")
    origin = collision.find("origin")
    centre = _vec(origin.get("xyz")) * scale
    shape_rot = _rpy_matrix(_vec(origin.get("rpy")))
    inertia = (
        shape_rot @ _shape_inertia(collision.find("geometry"), mass_kg, scale, path) @ shape_rot.T
    )
    box = collision.find("geometry/box")
    foot_box = None if box is None else np.concatenate([centre, _vec(box.get("size")) * scale])
    rot = Y_UP_TO_Z_UP
    if joint is None:
        kind, parent, offset = "free", None, np.zeros(3)
    else:
        kind = _JOINT_KIND.get(joint.get("type"))
        if kind is None:
            raise ValueError(f"{path}: joint {joint.get('name')!r} has unsupported type")
        parent = joint.find("parent").get("link")
        offset = _vec(joint.find("origin").get("xyz")) * scale
    spec = LinkSpec(
        name=name,
        parent=parent,
        joint=kind,
        offset_m=rot @ offset,
        mass_kg=mass_kg,
        com_m=rot @ centre,
        inertia_kgm2=rot @ inertia @ rot.T,
    )
    return spec, foot_box


@functools.cache
def load_deepmimic_humanoid(urdf_path: str | None = None) -> Character:
    """The DeepMimic humanoid as a ``Character`` (cached per path).

    Feet: the ankle links, each with ``<side>_toe`` and ``<side>_heel`` frames at the
    front and back edge of the foot box's sole, on its centre line.

    Args:
        urdf_path: the URDF; defaults to the copy in ``pybullet_data``.
    """
    path = Path(urdf_path) if urdf_path else deepmimic_urdf_path()
    # The shipped file has stray NUL bytes that XML parsers reject.
    root = ET.fromstring(path.read_bytes().replace(b"\x00", b""))
    joints = {j.find("child").get("link"): j for j in root.findall("joint")}
    links: list[LinkSpec] = []
    for link in root.findall("link"):
        name = link.get("name")
        if name == "base":  # massless placeholder; "root" becomes the free flyer
            continue
        joint = None if name == "root" else joints[name]
        spec, foot_box = _link_spec(link, joint, path, URDF_LENGTH_SCALE)
        if name.endswith("_ankle"):
            side = name.removesuffix("_ankle")
            (cx, cy, _), (sx, sy, _) = foot_box[:3], foot_box[3:]
            sole_y = cy - 0.5 * sy  # y-up link frame: the sole is the box's lowest face
            spec.frames[f"{side}_toe"] = Y_UP_TO_Z_UP @ np.array([cx + 0.5 * sx, sole_y, 0.0])
            spec.frames[f"{side}_heel"] = Y_UP_TO_Z_UP @ np.array([cx - 0.5 * sx, sole_y, 0.0])
        links.append(spec)
    model = build_model(links, "deepmimic_humanoid")
    feet = tuple(
        FootSpec(side, f"{side}_ankle", (f"{side}_toe", f"{side}_heel"))
        for side in ("left", "right")
    )
    return Character(name="deepmimic_humanoid", model=model, feet=feet, source=str(path))
