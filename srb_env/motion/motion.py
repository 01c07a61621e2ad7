"""The ``Motion`` type: a full-body clip as pinocchio configurations at a fixed rate."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from srb_env.character.character import Character
from srb_env.errors import MotionFormatError

#: Bounds a clip's values must keep, so that a corrupt one (a stray 1e300) is refused at
#: load instead of overflowing to NaN in the reference: root within 1 km of the origin,
#: joint angles within a full turn, frames at least 1 per second.
MAX_ROOT_POSITION_M = 1e3
MAX_JOINT_ANGLE_RAD = 2 * np.pi
MAX_FRAME_TIME_S = 1.0


class UniformFrames:
    """Time axis of a clip sampled every ``dt_s`` (mixin; the class defines ``num_frames``)."""

    dt_s: float
    num_frames: int

    @property
    def times_s(self) -> np.ndarray:
        """(T,) time stamps in seconds, starting at 0."""
        return np.arange(self.num_frames) * self.dt_s

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame; for a loop, one cycle."""
        return (self.num_frames - 1) * self.dt_s


@dataclass(frozen=True, eq=False)
class Motion(UniformFrames):
    """A full-body clip, in the project's z-up world frame.

    Attributes:
        name: short identifier (for example ``"walk"``).
        source: file it was read from.
        character: the character whose configurations ``q`` holds.
        dt_s: time between frames in seconds.
        q: (T, nq) pinocchio configurations.
        loop: True when the clip is one cycle whose last frame repeats the first
            (advanced by the cycle's root displacement), so it can play forever.
        v: (T, nv) generalized velocities, derived from ``q`` by central differences
            on the configuration manifold (one-sided at the ends; wrapped when
            ``loop``). In pinocchio's convention (free flyer twist in the root's
            local frame).
        clip_settings: the clip settings it was prepared with (``ClipSettings.to_dict``;
            empty when read directly), recorded in rollouts.
    """

    name: str
    source: str
    character: Character
    dt_s: float
    q: np.ndarray
    loop: bool
    v: np.ndarray = field(init=False)
    clip_settings: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        model = self.character.model
        if self.q.ndim != 2 or self.q.shape[1] != model.nq:
            raise MotionFormatError(
                f"{self.source}: configurations have shape {self.q.shape}, expected (T, {model.nq})"
            )
        if len(self.q) < 2:
            raise MotionFormatError(
                f"{self.source}: a motion needs at least 2 frames, got {len(self.q)}"
            )
        if not (np.isfinite(self.dt_s) and 0 < self.dt_s <= MAX_FRAME_TIME_S):
            raise MotionFormatError(
                f"{self.source}: frame time {self.dt_s} s must be in (0, {MAX_FRAME_TIME_S}] s"
            )
        bad = np.flatnonzero(~np.isfinite(self.q).all(axis=1))
        if bad.size:
            raise MotionFormatError(f"{self.source}: frame {bad[0]} has a NaN or infinite value")
        self._check_bounds()
        self.q.setflags(write=False)
        object.__setattr__(self, "v", self._velocities())
        self.v.setflags(write=False)

    def _check_bounds(self) -> None:
        """Root positions and revolute angles within ``MAX_ROOT_POSITION_M`` and
        ``MAX_JOINT_ANGLE_RAD`` (quaternions are unit: bounded already)."""
        model = self.character.model
        for joint, name in zip(model.joints[1:], model.names[1:], strict=True):
            kind = joint.shortname()
            if kind == "JointModelFreeFlyer":
                columns, bound, what = slice(joint.idx_q, joint.idx_q + 3), MAX_ROOT_POSITION_M, "m"
            elif kind.startswith(("JointModelR", "JointModelRevolute")) and joint.nq == 1:
                columns, bound, what = (
                    slice(joint.idx_q, joint.idx_q + 1),
                    MAX_JOINT_ANGLE_RAD,
                    "rad",
                )
            else:
                continue
            values = self.q[:, columns]
            beyond = np.argwhere(np.abs(values) > bound)
            if beyond.size:
                frame, axis = beyond[0]
                field = f"{name} position {'xyz'[axis]}" if what == "m" else f"{name} angle"
                raise MotionFormatError(
                    f"{self.source}: frame {frame}: {field} is {values[frame, axis]:.3g} {what}, "
                    f"beyond the bound of {bound:.3g} {what}"
                )

    def _velocities(self) -> np.ndarray:
        model, q, n = self.character.model, self.q, len(self.q)
        v = np.empty((n, model.nv))
        for i in range(n):
            lo, hi = max(i - 1, 0), min(i + 1, n - 1)
            v[i] = pin.difference(model, q[lo], q[hi]) / ((hi - lo) * self.dt_s)
        if self.loop and n > 2:
            # Frame n-1 repeats frame 0 one cycle on: both ends take the velocity across
            # the seam, from frame n-2 to frame 1 (shifted by the cycle, same local twist).
            seam = pin.difference(model, q[n - 2], q[n - 1]) + pin.difference(model, q[0], q[1])
            v[0] = v[n - 1] = seam / (2 * self.dt_s)
        return v

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return len(self.q)
