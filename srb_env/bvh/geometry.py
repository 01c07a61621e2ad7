"""A BVH file's geometry: its axes, its rest pose and the length unit it was written in."""

from __future__ import annotations

import numpy as np

from srb_env.bvh.format import BvhFile, BvhFormatError
from srb_env.spatial import Y_UP_TO_Z_UP

#: Up axes a BVH file may use; "y" is the BVH convention.
UP_AXES = ("y", "z")
#: Length units BVH files are written in, metres per unit. "cmu" is the unit of
#: the CMU mocap database's ASF skeletons (length 0.45 per inch: 1/0.45 inch).
UNIT_CONVENTIONS = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,
}
#: Rest-pose height (lowest to highest joint or End Site) of a typical adult
#: skeleton, metres. Skeleton heights stop at the head's end site, below the vertex.
TYPICAL_REST_HEIGHT_M = 1.7
#: Rest heights a known unit may give, metres; outside it the scale is continuous.
PLAUSIBLE_REST_HEIGHT_M = (0.5, 3.0)


def bvh_to_world_rotation(up_axis: str) -> np.ndarray:
    """(3, 3) rotation from a BVH file's axes to the project's z-up world."""
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis {up_axis!r} not in {UP_AXES}")
    return Y_UP_TO_Z_UP if up_axis == "y" else np.eye(3)


def rest_positions(bvh: BvhFile, scale: float, up_axis: str = "y") -> np.ndarray:
    """(J, 3) joint positions of the rest pose (all rotations zero), world metres.

    The root sits at its OFFSET.
    """
    rot = bvh_to_world_rotation(up_axis)
    pos = np.zeros((len(bvh.joints), 3))
    for index, joint in enumerate(bvh.joints):
        base = np.zeros(3) if joint.parent is None else pos[joint.parent]
        pos[index] = base + scale * (rot @ joint.offset)
    return pos


def rest_height(bvh: BvhFile, up_axis: str = "y") -> float:
    """Extent of the rest pose along the up axis (joints and End Sites), file units."""
    pos = rest_positions(bvh, 1.0, up_axis)
    rot = bvh_to_world_rotation(up_axis)
    ends = [pos[i] + rot @ j.end_site for i, j in enumerate(bvh.joints) if j.end_site is not None]
    heights = np.concatenate([pos[:, 2], [e[2] for e in ends]])
    return float(heights.max() - heights.min())


def guess_scale(bvh: BvhFile, up_axis: str = "y") -> float:
    """Metres per file unit, guessed from the rest-pose height.

    Rule: take the unit of ``UNIT_CONVENTIONS`` that brings the rest height
    (``rest_height``) closest, in ratio, to ``TYPICAL_REST_HEIGHT_M``. If that
    height still lies outside ``PLAUSIBLE_REST_HEIGHT_M`` (a toy, a giant, an
    unusual unit), the scale is ``TYPICAL_REST_HEIGHT_M / rest height`` instead.
    The CMU clip (rest height about 24 units) gets the CMU unit, 0.0564 m.

    Raises:
        BvhFormatError: when the rest pose has no height (all joints at one level).
    """
    height = rest_height(bvh, up_axis)
    if not height > 0:
        raise BvhFormatError(
            f"{bvh.source}:{bvh.joints[0].line}: the rest pose is flat along the "
            f"{up_axis} axis, so the unit cannot be guessed; pass scale="
        )
    best = min(
        UNIT_CONVENTIONS.values(), key=lambda u: abs(np.log(height * u / TYPICAL_REST_HEIGHT_M))
    )
    low, high = PLAUSIBLE_REST_HEIGHT_M
    if low <= height * best <= high:
        return best
    return TYPICAL_REST_HEIGHT_M / height
