"""Joint limits of a character, read off its reference clip, and their projection.

* Hinges (revolute joints: DeepMimic's knees and elbows) are one-sided: the straight
  pose (angle 0) is the limit, and the side the clip bends them to is allowed, so a
  knee never bends backwards. ``[0, pi]`` or ``[-pi, 0]`` by the sign of the clip's
  mean angle.
* Spherical joints stay within a cone: the geodesic distance on SO(3) (swing and twist
  together) from the clip's mean rotation of the joint is at most the clip's largest
  distance plus ``CONE_MARGIN_RAD`` (capped at pi), a range of motion at least as wide
  as the clip's and a little wider.

``project`` puts a configuration inside the limits (hinges clamped; a rotation outside
its cone moved back onto the cone along the geodesic to the mean).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

#: Extra range of a spherical joint beyond the clip's largest deviation, rad.
CONE_MARGIN_RAD = 0.5
#: A hinge angle beyond its straight limit by more than this counts as hyperextended.
HYPEREXTENSION_TOL_RAD = 0.01


@dataclass(frozen=True)
class Hinge:
    """A one-sided hinge: its name, q and v index, and bounds (rad)."""

    name: str
    idx_q: int
    idx_v: int
    lower_rad: float
    upper_rad: float


@dataclass(frozen=True)
class Cone:
    """A spherical joint's cone: name, q index (quaternion x, y, z, w), v index (3
    coordinates), mean rotation, half angle."""

    name: str
    idx_q: int
    idx_v: int
    mean_rot: np.ndarray
    half_angle_rad: float


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Hinge bounds and spherical cones of one character (module docstring).

    The arrays (set from ``hinges`` and ``cones``) gather the same limits for
    ``project``'s vectorised checks.
    """

    hinges: tuple[Hinge, ...]
    cones: tuple[Cone, ...]
    hinge_idx_q: np.ndarray = field(init=False, repr=False)
    hinge_idx_v: np.ndarray = field(init=False, repr=False)
    hinge_bounds_rad: tuple[np.ndarray, np.ndarray] = field(init=False, repr=False)
    cone_idx_q: np.ndarray = field(init=False, repr=False)
    cone_idx_v: np.ndarray = field(init=False, repr=False)
    cone_mean_quat: np.ndarray = field(init=False, repr=False)
    cone_half_angle_rad: np.ndarray = field(init=False, repr=False)
    cone_cos_half_angle: np.ndarray = field(init=False, repr=False)
    _cos_within: dict[float, np.ndarray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: the derived arrays are set once, here
        put(self, "hinge_idx_q", np.array([h.idx_q for h in self.hinges], dtype=int))
        put(self, "hinge_idx_v", np.array([h.idx_v for h in self.hinges], dtype=int))
        lower = np.array([h.lower_rad for h in self.hinges])
        put(self, "hinge_bounds_rad", (lower, np.array([h.upper_rad for h in self.hinges])))
        idx = [np.arange(c.idx_q, c.idx_q + 4) for c in self.cones]
        put(self, "cone_idx_q", np.array(idx, dtype=int).reshape(-1, 4))
        idx_v = [np.arange(c.idx_v, c.idx_v + 3) for c in self.cones]
        put(self, "cone_idx_v", np.array(idx_v, dtype=int).reshape(-1, 3))
        means = [pin.Quaternion(c.mean_rot).coeffs() for c in self.cones]
        put(self, "cone_mean_quat", np.array(means).reshape(-1, 4))
        put(self, "cone_half_angle_rad", np.array([c.half_angle_rad for c in self.cones]))
        put(self, "cone_cos_half_angle", np.cos(0.5 * self.cone_half_angle_rad))
        put(self, "_cos_within", {})

    def cone_cos_half_angle_within(self, slack_rad: float) -> np.ndarray:
        """(C,) cosines of half the cones' half angles less ``slack_rad`` (rad), kept per
        slack (the solver asks for one slack, every iteration)."""
        cached = self._cos_within.get(slack_rad)
        if cached is None:
            half = np.maximum(self.cone_half_angle_rad - slack_rad, 0.0)
            cached = self._cos_within[slack_rad] = np.cos(0.5 * half)
        return cached


def _mean_rotation(rots: np.ndarray) -> np.ndarray:
    """Chordal mean of (N, 3, 3) rotations (the rotation nearest their average)."""
    u, _, vt = np.linalg.svd(rots.mean(axis=0))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def _quat_rot(q: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w) to (N, 3, 3) rotations."""
    return np.array([pin.Quaternion(np.asarray(x, dtype=float)).toRotationMatrix() for x in q])


def limits_from_clip(model: pin.Model, clip_q: np.ndarray) -> JointLimits:
    """The limits of ``model``'s hinges and spherical joints from its clip ``clip_q`` (T, nq).

    Raises:
        ValueError: a hinge the clip holds straight on average (its bend side is unknown).
    """
    hinges, cones = [], []
    for j in range(2, model.njoints):
        joint, name = model.joints[j], model.names[j]
        kind = joint.shortname()
        if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
            mean = float(clip_q[:, joint.idx_q].mean())
            if abs(mean) < 1e-6:
                raise ValueError(f"hinge {name!r}: the clip keeps it straight; bend side unknown")
            lower, upper = (0.0, np.pi) if mean > 0 else (-np.pi, 0.0)
            hinges.append(Hinge(name, joint.idx_q, joint.idx_v, lower, upper))
        elif kind == "JointModelSpherical":
            rots = _quat_rot(clip_q[:, joint.idx_q : joint.idx_q + 4])
            mean_rot = _mean_rotation(rots)
            dist = np.array([np.linalg.norm(pin.log3(mean_rot.T @ r)) for r in rots])
            half = float(min(dist.max() + CONE_MARGIN_RAD, np.pi))
            cones.append(Cone(name, joint.idx_q, joint.idx_v, mean_rot, half))
    return JointLimits(tuple(hinges), tuple(cones))


def project(limits: JointLimits, q: np.ndarray) -> np.ndarray:
    """``q`` (nq,) moved inside ``limits`` (module docstring); a copy."""
    out = q.copy()
    if limits.hinges:
        lower, upper = limits.hinge_bounds_rad
        idx = limits.hinge_idx_q
        out[idx] = np.clip(out[idx], lower, upper)
    if limits.cones:
        quats = out[limits.cone_idx_q]  # (C, 4)
        # geodesic distance to the mean: 2 acos |<q, q_mean>| (unit quaternions)
        cos_half = np.abs(np.einsum("ci,ci->c", quats, limits.cone_mean_quat))
        outside = cos_half < limits.cone_cos_half_angle
        for c in np.flatnonzero(outside):
            cone = limits.cones[c]
            quat = pin.Quaternion(out[cone.idx_q : cone.idx_q + 4])
            rel = pin.log3(cone.mean_rot.T @ quat.toRotationMatrix())
            rot = cone.mean_rot @ pin.exp3(rel * (cone.half_angle_rad / np.linalg.norm(rel)))
            out[cone.idx_q : cone.idx_q + 4] = pin.Quaternion(rot).coeffs()
    return out


def past_limits(
    limits: JointLimits, q: np.ndarray, slack_rad: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """(``hinges_past``, ``cones_past``) of ``q`` in one call."""
    return hinges_past(limits, q, slack_rad), cones_past(limits, q, slack_rad)


def hinges_past(limits: JointLimits, q: np.ndarray, slack_rad: float = 0.0) -> np.ndarray:
    """(H,) hinges of ``q`` (nq,) within ``slack_rad`` of a bound or past it."""
    lower, upper = limits.hinge_bounds_rad
    angle = q[limits.hinge_idx_q]
    return (angle <= lower + slack_rad) | (angle >= upper - slack_rad)


def cones_past(limits: JointLimits, q: np.ndarray, slack_rad: float = 0.0) -> np.ndarray:
    """(C,) spherical joints of ``q`` (nq,) within ``slack_rad`` of their cone's edge or past it."""
    cos_half = np.abs(np.einsum("ci,ci->c", q[limits.cone_idx_q], limits.cone_mean_quat))
    if slack_rad == 0.0:
        return cos_half <= limits.cone_cos_half_angle
    return cos_half <= limits.cone_cos_half_angle_within(slack_rad)


def hyperextended_frames(limits: JointLimits, q: np.ndarray) -> np.ndarray:
    """(N,) True where a hinge of poses ``q`` (N, nq) is past its straight limit by more
    than ``HYPEREXTENSION_TOL_RAD``."""
    if not limits.hinges:
        return np.zeros(len(q), dtype=bool)
    lower, _ = limits.hinge_bounds_rad
    angles = q[:, [h.idx_q for h in limits.hinges]]
    past_straight = np.where(lower == 0.0, -angles, angles)  # the bound at 0 is the straight pose
    return (past_straight > HYPEREXTENSION_TOL_RAD).any(axis=1)
