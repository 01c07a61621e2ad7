"""The ``Character`` type: a pinocchio model plus what the SRB task needs to know of it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

#: Foot sides in the order used everywhere (arrays indexed by foot are [left, right]).
FOOT_SIDES = ("left", "right")


@dataclass(frozen=True)
class FootSpec:
    """One foot of a character.

    Attributes:
        side: "left" or "right".
        body_frame: pinocchio frame of the foot segment (its joint frame).
        contact_frames: pinocchio frames of the sole's contact points, toe first,
            heel last. Their x axis is the foot's forward direction.
    """

    side: str
    body_frame: str
    contact_frames: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Character:
    """A full-body character.

    Attributes:
        name: short identifier (also part of the rollout identity).
        model: pinocchio model, z-up, metres, kilograms; free-flyer root.
        feet: left foot then right foot.
        source: where the model came from (file path or description).
    """

    name: str
    model: pin.Model
    feet: tuple[FootSpec, FootSpec]
    source: str

    @property
    def mass_kg(self) -> float:
        """Total mass in kg."""
        return float(sum(inertia.mass for inertia in self.model.inertias))

    def frame_id(self, frame_name: str) -> int:
        """Index of a pinocchio frame, with a clear error for an unknown name."""
        if not self.model.existFrame(frame_name):
            names = [f.name for f in self.model.frames]
            raise KeyError(f"character {self.name!r} has no frame {frame_name!r}; frames: {names}")
        return self.model.getFrameId(frame_name)

    def contact_frame_ids(self) -> np.ndarray:
        """(2, K) frame ids of the contact points, [left, right] x [toe ... heel]."""
        return np.array([[self.frame_id(n) for n in foot.contact_frames] for foot in self.feet])
