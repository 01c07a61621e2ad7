"""A rigid box on the terrain that the character pushes with its hands (docs/objects.md).

The box slides without turning or tipping: its state is its horizontal centre and
velocity; its base follows the terrain height under its centre. Ground friction is
Coulomb with sticking, from its weight: each step the friction impulse is at most
``mu m g dt`` and stops the box exactly when that suffices (implicit in the velocity,
so a box at rest under a push below ``mu m g`` does not creep).

The character touches it through two contacts along the box's push axis d (its body x
axis, set once at the reset to the character's heading), both in the box's frame:

* the **hands**: the arms are a spring-damper of rest reach ``reach_m`` ahead of the COM
  (body frame, at ``hand_height_m`` above it) whose force along d is
  ``clip(k c + b dc/dt, 0, max_push_n)`` for the compression c of the arms against the
  near face: what the character can push, never more;
  the hands grip the face with Coulomb friction (coefficient ``hand_mu``, regularised by
  a viscous slope ``hand_slip_nspm``), so the character's sideways sway drags the box
  sideways and the box holds the character on it;
* the **chest**: a stiff penalty contact at ``torso_depth_m`` ahead of the COM, with no
  cap, pushing the chest out through the nearest side face (whichever it came by), so
  the body cannot pass into the box (its penetration, the box's interpenetration, stays
  near ``force / torso_stiffness``).

The hands act only while one of them lies over the near face (their centre within
``HAND_SPREAD_M`` of its width, and within ``hand_aim_m`` of its height: the arms aim
down or up at the face, so a body that leans back or bobs keeps its hands on it) and the
arms are shortened no further than the chest; the chest only within the box's height.
The SRB feels the opposite force at the contact point, through the contact QP as an
external wrench (:class:`srb_env.sim.simulation.Simulation`), so momentum is exchanged
exactly: the box's impulse is minus the SRB's (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from srb_env.fields import from_fields

#: The kinds of obstacles the ``obstacles`` setting takes.
OBSTACLE_KINDS = ("box",)
#: Half the distance between the hands on a box's face (m): about half a shoulder width.
#: The hands push while one of them is on the face; MMIK puts the wrists there.
HAND_SPREAD_M = 0.18

#: Fields that must be finite and > 0 (True) or >= 0 (False).
_POSITIVE = {
    "mass_kg": True,
    "friction_mu": False,
    "distance_m": True,
    "reach_m": True,
    "hand_height_m": False,
    "torso_depth_m": True,
    "arm_stiffness_npm": True,
    "arm_damping_nspm": False,
    "torso_stiffness_npm": True,
    "max_push_n": False,
    "hand_mu": False,
    "hand_slip_nspm": False,
    "hand_aim_m": False,
}


@dataclass(frozen=True)
class BoxSpec:
    """A pushable box (SI units; the env's ``obstacles=[{"kind": "box", ...}]``).

    Attributes:
        mass_kg: mass (kg), > 0.
        size_m: (3,) edge lengths along the box's x (the push axis), y and z (m), > 0.
        friction_mu: Coulomb friction with the ground, >= 0.
        distance_m: at the reset, the near face lies this far ahead of the SRB's COM
            along the clip's direction of travel (m), > 0.
        lateral_m: and this far to its left (m).
        reach_m: the arms' rest reach ahead of the COM, body frame (m), > 0.
        hand_height_m: the hands' height above the COM (m), >= 0.
        torso_depth_m: the chest's distance ahead of the COM (m), > 0, < ``reach_m``.
        arm_stiffness_npm, arm_damping_nspm: the arms' spring (N/m) and damper (N s/m).
        torso_stiffness_npm: the chest's penalty stiffness (N/m).
        max_push_n: the largest force the arms push with (N), >= 0.
        hand_mu: friction between the hands and the face, >= 0.
        hand_slip_nspm: its viscous regularisation (N s/m): the sideways force is
            ``min(hand_slip * slip speed, hand_mu * push)``.
        hand_aim_m: how far above the face's top edge or below its bottom the hands'
            rest point may lie and the arms still reach the face, at its nearest height
            (m, >= 0): the arms are fixed in the body frame, so a 10 degree lean back
            lifts the hands by ``reach_m sin(10 deg)``, about 0.1 m.
    """

    mass_kg: float = 20.0
    size_m: tuple[float, float, float] = (0.5, 0.6, 1.1)
    friction_mu: float = 0.5
    distance_m: float = 1.5
    lateral_m: float = 0.0
    reach_m: float = 0.55
    hand_height_m: float = 0.1
    torso_depth_m: float = 0.12
    arm_stiffness_npm: float = 600.0
    arm_damping_nspm: float = 150.0
    torso_stiffness_npm: float = 100000.0
    max_push_n: float = 300.0
    hand_mu: float = 0.3
    hand_slip_nspm: float = 400.0
    hand_aim_m: float = 0.2
    kind: str = field(default="box", repr=False)

    def __post_init__(self) -> None:
        if self.kind != "box":
            raise ValueError(f"obstacles: kind {self.kind!r}: choose one of {OBSTACLE_KINDS}")
        size = tuple(float(s) for s in np.asarray(self.size_m, dtype=float).reshape(-1))
        if len(size) != 3 or not all(math.isfinite(s) and s > 0 for s in size):
            raise ValueError(
                f"obstacles: box size_m must be 3 finite values > 0, got {self.size_m}"
            )
        object.__setattr__(self, "size_m", size)
        for name, positive in _POSITIVE.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise TypeError(f"obstacles: box {name} must be a number, got {value!r}")
            value = float(value)
            if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
                bound = ">" if positive else ">="
                raise ValueError(f"obstacles: box {name} must be finite and {bound} 0, got {value}")
            object.__setattr__(self, name, value)
        if not math.isfinite(self.lateral_m):
            raise ValueError(f"obstacles: box lateral_m must be finite, got {self.lateral_m}")
        object.__setattr__(self, "lateral_m", float(self.lateral_m))
        if self.torso_depth_m >= self.reach_m:
            raise ValueError(
                f"obstacles: box torso_depth_m ({self.torso_depth_m}) must be less than "
                f"reach_m ({self.reach_m})"
            )

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``kind`` first); ``obstacle_spec(spec.to_dict()) == spec``."""
        values = {f: getattr(self, f) for f in self.__dataclass_fields__ if f != "kind"}
        return {"kind": "box", **values, "size_m": list(self.size_m)}


def obstacle_spec(values: dict[str, Any] | BoxSpec) -> BoxSpec:
    """One obstacle from its dict (``{"kind": "box", ...}``).

    Raises:
        ValueError: a missing or unknown kind, unknown keys or bad values (named).
    """
    if isinstance(values, BoxSpec):
        return values
    if not isinstance(values, dict):
        raise TypeError(f"obstacles: each entry must be a dict with 'kind', got {values!r}")
    if values.get("kind") not in OBSTACLE_KINDS:
        raise ValueError(f"obstacles: kind {values.get('kind')!r}: choose one of {OBSTACLE_KINDS}")
    return from_fields(BoxSpec, dict(values), "obstacles")


class BoxState(NamedTuple):
    """A box's state (world frame): ``center_xy_m`` (2,), ``vel_xy_mps`` (2,), and its
    push axis ``axis_xy`` (2,), a unit vector fixed at the reset."""

    center_xy_m: np.ndarray
    vel_xy_mps: np.ndarray
    axis_xy: np.ndarray


class HandContact(NamedTuple):
    """The character-box interaction of one step (world frame).

    Attributes:
        force_on_box_n: (3,) the force on the box (horizontal; N).
        wrench_on_body: (6,) what the SRB feels: minus that force at the hands and the
            chest (force N, torque about the COM N m).
        hand_point_m: (3,) the hands on the face (the arms' rest reach when they do not
            touch it).
        hands_on_box: the arms push (compression > 0).
        penetration_m: how far the chest is inside the face (m, 0 when not).
    """

    force_on_box_n: np.ndarray
    wrench_on_body: np.ndarray
    hand_point_m: np.ndarray
    hands_on_box: bool
    penetration_m: float


def placed_box(spec: BoxSpec, com_pos_m: np.ndarray, heading_rad: float) -> BoxState:
    """The box at the reset: its near face ``distance_m`` ahead of the COM along
    ``heading_rad`` (rad about z), ``lateral_m`` to the left, its push axis along that
    heading, at rest."""
    axis = np.array([math.cos(heading_rad), math.sin(heading_rad)])
    left = np.array([-axis[1], axis[0]])
    center = (
        np.asarray(com_pos_m, dtype=float)[:2]
        + (spec.distance_m + 0.5 * spec.size_m[0]) * axis
        + spec.lateral_m * left
    )
    return BoxState(center, np.zeros(2), axis)


def _box_coordinates(state: BoxState, point_m: np.ndarray) -> tuple[float, float]:
    """(along the push axis, across it) of a point relative to the box's centre (m)."""
    axis = state.axis_xy
    rel = point_m[:2] - state.center_xy_m
    return rel[0] * axis[0] + rel[1] * axis[1], -rel[0] * axis[1] + rel[1] * axis[0]


def over_footprint(spec: BoxSpec, state: BoxState, point_m: np.ndarray) -> bool:
    """Whether the horizontal position of ``point_m`` (2 or 3 values) lies over the box's
    footprint."""
    along, across = _box_coordinates(state, np.asarray(point_m, dtype=float))
    return abs(along) <= 0.5 * spec.size_m[0] and abs(across) <= 0.5 * spec.size_m[1]


def _within_height(spec: BoxSpec, point_m: np.ndarray, base_z_m: float) -> bool:
    return base_z_m <= point_m[2] <= base_z_m + spec.size_m[2]


def _arms_force(spec: BoxSpec, state: BoxState, slip: np.ndarray, gap: float) -> np.ndarray:
    """(3,) the arms' force on the box for a compression ``-gap`` > 0 and the hands'
    velocity ``slip`` (3,) relative to the box: the capped spring-damper along the axis
    and the hands' grip across it."""
    axis3 = np.array([state.axis_xy[0], state.axis_xy[1], 0.0])
    side3 = np.array([-state.axis_xy[1], state.axis_xy[0], 0.0])
    push = spec.arm_stiffness_npm * -gap + spec.arm_damping_nspm * float(slip @ axis3)
    normal = min(max(push, 0.0), spec.max_push_n)
    grip = spec.hand_mu * normal
    sideways = min(max(spec.hand_slip_nspm * float(slip @ side3), -grip), grip)
    return normal * axis3 + sideways * side3


def _chest_force(spec: BoxSpec, state: BoxState, chest_m: np.ndarray) -> tuple[np.ndarray, float]:
    """The chest's penalty force on the box (3,) and its depth inside (m): the point is
    pushed out through the nearest side face, whichever it entered by."""
    along, across = _box_coordinates(state, chest_m)
    hx, hy = 0.5 * spec.size_m[0], 0.5 * spec.size_m[1]
    depths = (along + hx, hx - along, across + hy, hy - across)
    depth = min(depths)
    if depth <= 0.0:
        return np.zeros(3), 0.0
    ax, ay = state.axis_xy
    outward = ((-ax, -ay), (ax, ay), (ay, -ax), (-ay, ax))[depths.index(depth)]
    return -spec.torso_stiffness_npm * depth * np.array([outward[0], outward[1], 0.0]), depth


def hand_contact(
    spec: BoxSpec,
    state: BoxState,
    body_pos_m: np.ndarray,
    body_rot: np.ndarray,
    body_vel: tuple[np.ndarray, np.ndarray],
    base_z_m: float,
) -> HandContact:
    """The arms' and the chest's force on the box now (see the module docstring).

    Args:
        spec, state: the box.
        body_pos_m, body_rot: the SRB's COM (3,) and orientation (3, 3).
        body_vel: the SRB's linear (3,, m/s) and angular (3,, rad/s) velocity, world.
        base_z_m: the terrain height under the box's centre (m).
    """
    axis3 = np.array([state.axis_xy[0], state.axis_xy[1], 0.0])
    box_vel3 = np.array([state.vel_xy_mps[0], state.vel_xy_mps[1], 0.0])
    on_box, wrench = np.zeros(3), np.zeros(6)

    r = body_rot @ np.array([spec.reach_m, 0.0, spec.hand_height_m])
    hand_point, hands = body_pos_m + r, False
    along, across = _box_coordinates(state, hand_point)
    gap = -0.5 * spec.size_m[0] - along
    # The arms aim at the face's nearest height within hand_aim_m.
    aim = min(max(hand_point[2], base_z_m), base_z_m + spec.size_m[2]) - hand_point[2]
    # One hand on the face pushes: the force acts at the face's nearest point.
    half_width = 0.5 * spec.size_m[1]
    inward = min(max(across, -half_width), half_width) - across
    # The arms shorten at most to the chest: a hand deeper in came in from elsewhere.
    if (
        -(spec.reach_m - spec.torso_depth_m) < gap < 0.0
        and abs(across) <= half_width + HAND_SPREAD_M
        and abs(aim) <= spec.hand_aim_m
    ):
        slip = body_vel[0] + np.cross(body_vel[1], r) - box_vel3
        force = _arms_force(spec, state, slip, gap)
        side3 = np.array([-state.axis_xy[1], state.axis_xy[0], 0.0])
        r = r + gap * axis3 + inward * side3 + np.array([0.0, 0.0, aim])  # on the face
        hand_point, hands = body_pos_m + r, True
        on_box += force
        wrench[:3] -= force
        wrench[3:] -= np.cross(r, force)

    chest_r = body_rot @ np.array([spec.torso_depth_m, 0.0, 0.0])
    depth = 0.0
    if _within_height(spec, body_pos_m + chest_r, base_z_m):
        force, depth = _chest_force(spec, state, body_pos_m + chest_r)
        on_box += force
        wrench[:3] -= force
        wrench[3:] -= np.cross(chest_r, force)
    return HandContact(on_box, wrench, hand_point, hands, depth)


def advance_box(
    spec: BoxSpec, state: BoxState, force_n: np.ndarray, gravity_mps2: float, dt_s: float
) -> BoxState:
    """The box after one step of ``dt_s`` under a horizontal ``force_n`` (3,) and its
    ground friction (Coulomb, implicit: a box that friction can stop stops exactly)."""
    vel = state.vel_xy_mps + (dt_s / spec.mass_kg) * np.asarray(force_n, dtype=float)[:2]
    speed = math.hypot(vel[0], vel[1])
    stop = spec.friction_mu * gravity_mps2 * dt_s  # the most friction removes in a step
    vel = np.zeros(2) if speed <= stop else vel * (1.0 - stop / speed)
    return BoxState(state.center_xy_m + dt_s * vel, vel, state.axis_xy)


def box_corners_m(spec: BoxSpec, state: BoxState, base_z_m: float) -> np.ndarray:
    """(8, 3) the box's corners, world frame (bottom four first, counter-clockwise)."""
    ax, ay = state.axis_xy
    hx, hy = 0.5 * spec.size_m[0], 0.5 * spec.size_m[1]
    corners = []
    for z in (base_z_m, base_z_m + spec.size_m[2]):
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            x, y = sx * hx, sy * hy
            corners.append(
                (state.center_xy_m[0] + ax * x - ay * y, state.center_xy_m[1] + ay * x + ax * y, z)
            )
    return np.array(corners)
