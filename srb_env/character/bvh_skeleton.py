"""A BVH hierarchy as a ``Character``: body segments, masses and feet from joint names.

Each BVH joint becomes one link of a pinocchio model (``build_model``): the
root a free flyer, a joint with rotation channels a spherical joint, a joint
without rotation channels a fixed link merged into its parent. The link of
joint J is the bone from J to its distal point: its child (the longest one in
the same body segment when it has several), else its End Site, else J itself.

Masses and inertias come from de Leva (1996) (``anthropometry.DE_LEVA_MALE``).
Every bone is assigned a segment from its name (``segment_of``); a bone whose
name matches no rule takes its parent's segment, so fingers, eyes and end
bones join their limb or the head. A segment's mass is split over its bones in
proportion to bone length (equally when they all have zero length); a bone's
COM lies at the de Leva COM fraction along it, and its inertia is that of an
axially symmetric rod whose radii of gyration are the de Leva fractions (mean of
sagittal and transverse for the two cross axes) times the segment's extent (the
largest distance between two of its joint or End Site points). The mass of a
segment that no bone matches is spread over all bones in proportion to the
mass they already have, so the total is always ``total_mass_kg``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srb_env.bvh.format import BvhFile
from srb_env.bvh.geometry import bvh_to_world_rotation, rest_height, rest_positions
from srb_env.character.anthropometry import ANKLE_HEIGHT_FRACTION, DE_LEVA_MALE, rod_inertia
from srb_env.character.builder import LinkSpec, build_model
from srb_env.character.character import FOOT_SIDES, Character, FootSpec

#: The heel contact point lies this fraction of the ankle-to-toe-tip ground
#: distance behind the ankle (the calcaneus reaches about 5 cm behind the ankle
#: of a 20 cm ankle-to-toe foot).
HEEL_BACK_FRACTION = 0.25

# (regex on the lower-case name without namespace and side, part); first match wins.
_RULES = (
    (r"hipjoint|pelvis|^root$", "pelvis"),
    (r"toe", "toe"),
    (r"foot|ankle", "foot"),
    (r"upleg|upperleg|thigh|hip|femur", "thigh"),
    (r"leg|knee|shin|calf|tibia", "shank"),
    (r"hand|wrist|finger|thumb|palm", "hand"),
    (r"forearm|lowerarm|elbow|radius", "forearm"),
    (r"collar|clavicle|shoulder", "clavicle"),
    (r"arm|humerus", "upper_arm"),
    (r"head|neck|skull|jaw|eye", "head"),
    (r"spine|chest|back|torso|abdomen|waist|thorax", "trunk"),
)
#: de Leva segment of each part that is not a segment itself.
_PART_SEGMENT = {"pelvis": "trunk", "clavicle": "trunk", "toe": "foot"}
_SIDE_PREFIX = re.compile(r"^(left|right)[_\- .]?|^([lr])[_\- .]")
_SIDE_SUFFIX = re.compile(r"[_\- .]?(left|right)$|[_\- .]([lr])$")
_LIMB_WORDS = re.compile(
    r"^(hip|upleg|leg|knee|foot|ankle|toe|collar|shoulder|arm|fore|elbow|"
    r"wrist|hand|finger|thumb|thigh|shin)"
)


def _bare_name(name: str) -> str:
    """Lower-case name without a namespace such as ``mixamorig:``."""
    return name.rsplit(":", 1)[-1].rsplit("|", 1)[-1].lower()


def side_of(name: str) -> str | None:
    """ "left", "right" or None, from a joint name.

    Recognises ``Left``/``Right`` prefixes and suffixes (``LeftFoot``, ``foot_left``),
    one-letter prefixes before a separator or a capital (``l_foot``, ``LThumb``,
    ``RHipJoint``), one-letter suffixes after a separator (``foot.L``), and a lower-case
    one-letter prefix before a limb word (``lhand``, ``rfingers``).
    """
    bare = _bare_name(name)
    original = name.rsplit(":", 1)[-1]
    match = _SIDE_PREFIX.match(bare) or _SIDE_SUFFIX.search(bare)
    letter = None
    if match:
        letter = (match.group(1) or match.group(2))[0]
    elif re.match(r"^[LR][A-Z]", original) or (
        bare[:1] in ("l", "r") and _LIMB_WORDS.match(bare[1:])
    ):
        letter = bare[0]
    return {"l": "left", "r": "right"}.get(letter)


def _strip_side(bare: str, side: str | None) -> str:
    if side is None:
        return bare
    for pattern in (_SIDE_PREFIX, _SIDE_SUFFIX):
        stripped = pattern.sub("", bare, count=1)
        if stripped != bare:
            return stripped
    return bare[1:]


@dataclass(frozen=True)
class BoneClass:
    """What a BVH joint's bone is.

    Attributes:
        part: the matched body part: a key of ``DE_LEVA_MALE``, or "pelvis",
            "clavicle" (both in the trunk) or "toe" (in the foot).
        side: "left", "right" or None.
    """

    part: str
    side: str | None

    @property
    def segment(self) -> str:
        """The de Leva segment (a key of ``DE_LEVA_MALE``) the bone belongs to."""
        return _PART_SEGMENT.get(self.part, self.part)


def _label(word: str) -> str | None:
    return next((label for rule, label in _RULES if re.search(rule, word)), None)


def segment_of(names: list[str], parents: list[int | None]) -> list[BoneClass]:
    """Classify the bones of a hierarchy by name (see the module docstring).

    ``shoulder`` means the clavicle when a child is named as an upper arm
    (Mixamo's ``LeftShoulder`` -> ``LeftArm``), else the upper arm itself (cgspeed's
    CMU ``LeftCollar`` -> ``LeftShoulder`` -> ``LeftElbow``, DeepMimic's
    ``left_shoulder`` -> ``left_elbow``).

    Args:
        names: joint names, parents before children.
        parents: parent index of each joint, None for the root.
    """
    words = [_strip_side(_bare_name(name), side_of(name)) for name in names]
    out: list[BoneClass] = []
    for index, (name, parent) in enumerate(zip(names, parents, strict=True)):
        side, word = side_of(name), words[index]
        if parent is None:
            part = "pelvis"
        else:
            part = _label(word)
            if part == "thigh" and side is None:
                part = "pelvis"  # "Hips", "hip_center"
            if part == "clavicle" and "shoulder" in word:
                children = [words[c] for c, p in enumerate(parents) if p == index]
                if not any(_label(w) == "upper_arm" for w in children):
                    part = "upper_arm"
            if part is None:
                part = "toe" if out[parent].part == "toe" else out[parent].segment
                side = side or out[parent].side
        out.append(BoneClass(part, side))
    return out


def _distal_points(
    bvh: BvhFile, classes: list[BoneClass], offsets: np.ndarray, to_world: np.ndarray
) -> np.ndarray:
    """(J, 3) end point of each joint's bone in its link frame, metres (module docstring).

    Args:
        offsets: (J, 3) joint offsets in metres, world axes.
        to_world: (3, 3) file axes to world axes, times metres per file unit.
    """
    distal = np.zeros((len(bvh.joints), 3))
    for index, joint in enumerate(bvh.joints):
        children = [c for c, j in enumerate(bvh.joints) if j.parent == index]
        same = [c for c in children if classes[c].segment == classes[index].segment]
        pool = same or children
        if pool:
            distal[index] = max((offsets[c] for c in pool), key=np.linalg.norm)
        if not distal[index].any() and joint.end_site is not None:
            distal[index] = to_world @ joint.end_site
    return distal


def _masses(classes: list[BoneClass], lengths: np.ndarray, total_mass_kg: float) -> np.ndarray:
    masses = np.zeros(len(classes))
    for name, seg in DE_LEVA_MALE.items():
        for side in ("left", "right") if seg.count == 2 else (None,):
            bones = [
                i
                for i, c in enumerate(classes)
                if c.segment == name and (side is None or c.side == side)
            ]
            if not bones:
                continue
            share = lengths[bones] if lengths[bones].sum() > 0 else np.ones(len(bones))
            masses[bones] += seg.mass_fraction * share / share.sum()
    if masses.sum() <= 0:
        masses = lengths if lengths.sum() > 0 else np.ones(len(classes))
    # Segments without bones: spread their fraction over the others, keeping ratios.
    return masses * (total_mass_kg / masses.sum())


def _foot_joints(
    bvh: BvhFile, classes: list[BoneClass], foot_joints: dict[str, tuple[str, str | None]] | None
) -> dict[str, tuple[int, int | None]]:
    """Per side, the (ankle joint, toe joint or None) indices."""
    names = [j.name for j in bvh.joints]
    found: dict[str, tuple[int, int | None]] = {}
    for side in FOOT_SIDES:
        if foot_joints is not None:
            if side not in foot_joints:
                raise ValueError(f"foot_joints needs a {side!r} entry, got {sorted(foot_joints)}")
            ankle_name, toe_name = foot_joints[side]
            for wanted in (ankle_name, toe_name):
                if wanted is not None and wanted not in names:
                    raise ValueError(
                        f"{bvh.source}: foot_joints names {wanted!r}, which is not a joint; "
                        f"joints: {names}"
                    )
            ankle = names.index(ankle_name)
            toe = None if toe_name is None else names.index(toe_name)
        else:
            feet = [i for i, c in enumerate(classes) if c.segment == "foot" and c.side == side]
            ankles = [i for i in feet if classes[i].part == "foot"]
            if not ankles:
                raise ValueError(
                    f"{bvh.source}: no {side} foot joint found by name (looked for "
                    f"'{side.capitalize()}Foot', '{side[0].upper()}_ankle', ...); pass "
                    f"foot_joints={{'left': (ankle, toe), 'right': (ankle, toe)}}; joints: {names}"
                )
            ankle = ankles[0]
            toes = [i for i in feet if classes[i].part == "toe" and bvh.joints[i].parent == ankle]
            toe = toes[0] if toes else None
        found[side] = (ankle, toe)
    return found


def _contact_points(
    bvh: BvhFile, ankle: int, toe: int | None, scale: float, rot: np.ndarray, stature_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Toe and heel points (3,) in the ankle link frame, metres, z up at rest.

    The sole is the plane ``ANKLE_HEIGHT_FRACTION * stature`` below the ankle in
    the rest pose (lower if a foot point of the skeleton lies lower). The toe point
    is the tip of the toes (the toe joint's End Site or distal child, else the toe
    joint, else the ankle's own End Site or child) dropped onto the sole; the heel
    point lies ``HEEL_BACK_FRACTION`` of the ankle-to-toe ground distance behind the
    ankle, on the sole.
    """
    joints = bvh.joints

    def tip_of(index: int) -> np.ndarray | None:
        if joints[index].end_site is not None:
            return joints[index].end_site
        children = [c for c, j in enumerate(joints) if j.parent == index]
        if children:
            return max((joints[c].offset for c in children), key=np.linalg.norm)
        return None

    points = [np.zeros(3)]
    if toe is not None:
        toe_at = rot @ joints[toe].offset * scale
        points.append(toe_at)
        tip = tip_of(toe)
        points.append(toe_at + (np.zeros(3) if tip is None else rot @ tip * scale))
    else:
        tip = tip_of(ankle)
        if tip is None:
            raise ValueError(
                f"{bvh.source}: foot joint {joints[ankle].name!r} has no toe joint, child or "
                "End Site to place the toe contact point"
            )
        points.append(rot @ tip * scale)
    tip_point = points[-1]
    sole_z = min(-ANKLE_HEIGHT_FRACTION * stature_m, min(p[2] for p in points))
    forward = np.array([tip_point[0], tip_point[1], 0.0])
    toe_contact = np.array([tip_point[0], tip_point[1], sole_z])
    heel_contact = np.array([*(-HEEL_BACK_FRACTION * forward[:2]), sole_z])
    return toe_contact, heel_contact


def bvh_character(
    bvh: BvhFile,
    scale: float,
    *,
    total_mass_kg: float = 70.0,
    foot_joints: dict[str, tuple[str, str | None]] | None = None,
    up_axis: str = "y",
    name: str | None = None,
) -> Character:
    """The character of a BVH hierarchy (see the module docstring for the rules).

    Args:
        bvh: the parsed file.
        scale: metres per file unit.
        total_mass_kg: body mass; the links' masses sum to it.
        foot_joints: per side ``(ankle joint, toe joint or None)`` names, overriding
            the detection by name, e.g. ``{"left": ("LeftFoot", "LeftToeBase"),
            "right": ("RightFoot", "RightToeBase")}``.
        up_axis: the file's up axis ("y" for standard BVH).
        name: character name; defaults to the file stem.

    Returns:
        A character whose joints and links carry the BVH joint names and whose
        feet have ``<side>_toe`` and ``<side>_heel`` frames on the ankle link.

    Raises:
        ValueError: on a non-positive scale or mass, on foot joints that are not in
            the file, or when no foot is found by name.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale {scale} m per file unit must be > 0")
    if not (np.isfinite(total_mass_kg) and total_mass_kg > 0):
        raise ValueError(f"total_mass_kg {total_mass_kg} must be > 0")
    rot = bvh_to_world_rotation(up_axis)
    joints = bvh.joints
    offsets = np.array([rot @ j.offset * scale for j in joints])
    offsets[0] = 0.0  # the free flyer carries the root position
    classes = segment_of([j.name for j in joints], [j.parent for j in joints])
    distal = _distal_points(bvh, classes, offsets, scale * rot)
    lengths = np.linalg.norm(distal, axis=1)
    masses = _masses(classes, lengths, total_mass_kg)

    # Segment extent: largest distance between two of its points in the rest pose.
    rest = rest_positions(bvh, scale, up_axis)
    points: dict[tuple[str, str | None], list[np.ndarray]] = {}
    for index, c in enumerate(classes):
        points.setdefault((c.segment, c.side), []).extend(
            [rest[index], rest[index] + distal[index]]
        )
    span = {
        key: max(float(np.linalg.norm(a - b)) for a in pts for b in pts)
        for key, pts in points.items()
    }
    stature_m = rest_height(bvh, up_axis) * scale
    feet = _foot_joints(bvh, classes, foot_joints)
    frames: dict[int, dict[str, np.ndarray]] = {}
    for side, (ankle, toe) in feet.items():
        toe_point, heel_point = _contact_points(bvh, ankle, toe, scale, rot, stature_m)
        frames[ankle] = {f"{side}_toe": toe_point, f"{side}_heel": heel_point}

    links = []
    for index, (joint, c) in enumerate(zip(joints, classes, strict=True)):
        seg = DE_LEVA_MALE[c.segment]
        fraction = 1 - seg.com_fraction if seg.cranial_first else seg.com_fraction
        length = span[(c.segment, c.side)]
        sag, trans, long = seg.radii_fraction
        radii = (0.5 * (sag + trans) * length, long * length)
        if joint.parent is None:
            kind = "free"
        else:
            kind = "spherical" if joint.rotation_axes else "fixed"
        links.append(
            LinkSpec(
                name=joint.name,
                parent=None if joint.parent is None else joints[joint.parent].name,
                joint=kind,
                offset_m=offsets[index],
                mass_kg=float(masses[index]),
                com_m=fraction * distal[index],
                inertia_kgm2=rod_inertia(float(masses[index]), distal[index], radii),
                frames=frames.get(index, {}),
            )
        )
    stem = name or Path(bvh.source).stem
    model = build_model(links, stem)
    foot_specs = tuple(
        FootSpec(side, joints[feet[side][0]].name, (f"{side}_toe", f"{side}_heel"))
        for side in FOOT_SIDES
    )
    return Character(name=stem, model=model, feet=foot_specs, source=bvh.source)
