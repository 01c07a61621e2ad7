"""Objects in the character's world besides the terrain: the pushable box
(:mod:`~srb_env.objects.pushable_box`), simulated with the SRB by
:class:`srb_env.sim.simulation.Simulation` (docs/objects.md)."""

from srb_env.objects.pushable_box import (
    OBSTACLE_KINDS,
    BoxSpec,
    BoxState,
    HandContact,
    advance_box,
    box_corners_m,
    hand_contact,
    obstacle_spec,
    over_footprint,
    placed_box,
)

__all__ = [
    "OBSTACLE_KINDS",
    "BoxSpec",
    "BoxState",
    "HandContact",
    "advance_box",
    "box_corners_m",
    "hand_contact",
    "obstacle_spec",
    "over_footprint",
    "placed_box",
]
