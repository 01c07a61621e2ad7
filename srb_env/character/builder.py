"""Build a pinocchio ``Model`` from a list of links (pinocchio-example style)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

#: Joint kinds a link may hang from. "free" only for the root.
JOINT_KINDS = ("free", "spherical", "revolute_x", "revolute_y", "revolute_z", "fixed")


@dataclass(frozen=True)
class LinkSpec:
    """One rigid link and the joint that connects it to its parent.

    Attributes:
        name: link name; the joint and the body frame are given this name too.
        parent: parent link name, or None for the root.
        joint: one of ``JOINT_KINDS``.
        offset_m: (3,) joint origin in the parent link's frame.
        mass_kg: link mass.
        com_m: (3,) centre of mass in the link frame.
        inertia_kgm2: (3, 3) rotational inertia about the COM, link axes.
        frames: extra named points (3,) fixed to the link (contact points, end sites).
    """

    name: str
    parent: str | None
    joint: str
    offset_m: np.ndarray
    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray
    frames: dict[str, np.ndarray] = field(default_factory=dict)


def _joint_model(kind: str) -> pin.JointModel:
    return {
        "free": pin.JointModelFreeFlyer,
        "spherical": pin.JointModelSpherical,
        "revolute_x": pin.JointModelRX,
        "revolute_y": pin.JointModelRY,
        "revolute_z": pin.JointModelRZ,
    }[kind]()


def build_model(links: list[LinkSpec], name: str) -> pin.Model:
    """Assemble links (parents before children) into a pinocchio model.

    Fixed links are merged into their parent body (inertia appended, a body frame
    added), so the configuration holds only the moving joints, in list order.

    Raises:
        ValueError: on an unknown joint kind, a missing parent, a non-free root, or a
            non-positive mass.
    """
    model = pin.Model()
    model.name = name
    # link name -> (joint id, placement of the link frame in that joint's frame)
    attach: dict[str, tuple[int, pin.SE3]] = {}
    for link in links:
        if link.joint not in JOINT_KINDS:
            raise ValueError(f"link {link.name!r}: joint kind {link.joint!r} not in {JOINT_KINDS}")
        if link.mass_kg < 0 or not np.isfinite(link.mass_kg):
            raise ValueError(f"link {link.name!r}: mass {link.mass_kg} kg must be >= 0")
        if link.parent is None:
            if link.joint != "free" or attach:
                raise ValueError(f"link {link.name!r}: only the first link is the free root")
            parent_joint, parent_placement = 0, pin.SE3.Identity()
        elif link.parent not in attach:
            raise ValueError(f"link {link.name!r}: parent {link.parent!r} is not defined before it")
        else:
            parent_joint, parent_placement = attach[link.parent]
        joint_placement = parent_placement * pin.SE3(np.eye(3), np.asarray(link.offset_m, float))
        inertia = pin.Inertia(link.mass_kg, np.asarray(link.com_m, float), link.inertia_kgm2)
        if link.joint == "fixed":
            joint_id, body_placement = parent_joint, joint_placement
            model.appendBodyToJoint(joint_id, inertia, body_placement)
        else:
            joint_id = model.addJoint(
                parent_joint, _joint_model(link.joint), joint_placement, link.name
            )
            body_placement = pin.SE3.Identity()
            model.appendBodyToJoint(joint_id, inertia, body_placement)
        parent_frame = model.getFrameId(link.parent) if link.parent else 0
        model.addBodyFrame(link.name, joint_id, body_placement, parent_frame)
        body_frame = model.getFrameId(link.name)
        for frame_name, point in link.frames.items():
            placement = body_placement * pin.SE3(np.eye(3), np.asarray(point, float))
            model.addFrame(
                pin.Frame(frame_name, joint_id, body_frame, placement, pin.FrameType.OP_FRAME)
            )
        attach[link.name] = (joint_id, body_placement)
    return model
