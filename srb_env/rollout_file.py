"""The rollout file: what an SRB simulation did, step by step; the input of ``mmik``.

The whole contract between the env and ``mmik``: a versioned ``.npz``
(:mod:`srb_env.npz_file`) holding one array per field of ``Rollout``, the per-step
tracking target among them, plus a JSON ``meta`` entry with the env's full configuration
(every keyword, through the configs' own ``to_dict``), the reference motion's identity
and the policy. Written atomically; ``load_rollout`` checks the version, the presence,
shapes and finiteness of every array and that rotations are rotations, and names the
file and the field in its errors.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from srb_env.motion.motion import Motion
from srb_env.npz_file import NpzFormatError, load_npz, save_npz
from srb_env.reference.srb_reference import ReferenceSRB

ROLLOUT_KIND = "rollout"
#: 4: the controllers in force per step (``controller``, ``blend_weight``, ``clip_time_s``,
#: ``meta["controllers"]``) and the boxes (``box_*``, ``hand_*``); a reader of version 3
#: refuses these files by their version.
ROLLOUT_FORMAT_VERSION = 4
#: Largest deviation of a recorded rotation from orthonormality, max |R^T R - I|.
ROTATION_TOLERANCE = 1e-6


def motion_meta(motion: Motion, ref: ReferenceSRB) -> dict[str, Any]:
    """The ``meta["motion"]`` entry identifying the clip a rollout tracked: ``name``,
    ``source`` (the file it was read from), ``reference_key`` (``ReferenceSRB.key``) and
    ``character`` (``Character.name``); ``mmik`` refuses a rollout that does not match.
    ``clip`` holds the clip settings in force (``Motion.clip_settings``), which ``mmik``
    reads the clip with again."""
    return {
        "name": motion.name,
        "source": motion.source,
        "reference_key": ref.key,
        "character": motion.character.name,
        "clip": dict(motion.clip_settings),
    }


def one_controller(reference_time_s: np.ndarray) -> dict[str, np.ndarray]:
    """The ``controller``, ``blend_weight`` and ``clip_time_s`` arrays of a rollout of
    one policy alone (controller 0 throughout), for (N,) reference times."""
    tau = np.asarray(reference_time_s, dtype=float)
    return {
        "controller": np.zeros((len(tau), 2), dtype=np.int64),
        "blend_weight": np.zeros(len(tau)),
        "clip_time_s": np.column_stack([tau, tau]),
    }


class RolloutFormatError(NpzFormatError):
    """A rollout file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class Rollout:
    """N recorded steps of an SRB simulation (world frame, z up, SI units).

    F = 2 feet [left, right], K contact points per foot [toe ... heel].

    Attributes:
        meta: JSON-compatible description: ``env`` (``id`` and ``config``, every keyword
            of the env as ``SRBTrackEnv.config()`` gives it), ``motion`` (``name``,
            ``source``, ``reference_key``, ``character``; the env's clip, that of
            controller 0), ``policy`` (name or path, or None), ``dt_s`` (time between
            recorded steps), ``controllers`` (per controller index, its ``policy`` and
            ``motion``; one entry for a single policy), ``randomization`` (the
            episode's draw with ``randomize``: ``SRBTrackEnv.randomization``; None or
            absent without).
        time_s: (N,) simulation time.
        reference_time_s: (N,) reference time tau (grows across cycles; phase-adjusted).
        phase_rad: (N,) phase psi in [0, 2 pi).
        com_pos_m: (N, 3) SRB position (its COM).
        rot: (N, 3, 3) SRB orientation, body to world.
        lin_vel_mps: (N, 3) COM velocity.
        ang_vel_radps: (N, 3) angular velocity, world frame.
        foot_pos_m: (N, F, 3) foot positions on the terrain.
        foot_yaw_rad: (N, F) foot headings.
        contact: (N, F) stance flags.
        contact_points_m: (N, F, K, 3) contact-point positions.
        contact_force_n: (N, F, K, 3) contact forces (zero for swing feet).
        push_force_n: (N, 3) external force acting over the step (zero when none).
        push_point_m: (N, 3) its point of application (the COM when none).
        tracking_com_pos_m: (N, 3) the COM the env's PD law and reward tracked (the
            reference COM on the terrain; with ``reference_anchor="body"`` at the SRB's
            own horizontal position).
        tracking_rot: (N, 3, 3) the orientation they tracked (the reference's; turned
            about z with ``reference_anchor="root"``).
        controller: (N, 2) int, the controllers A and B in force (indices into
            ``meta["controllers"]``; (i, i) when one acts alone).
        blend_weight: (N,) the weight of B in [0, 1] (0 when one acts alone).
        clip_time_s: (N, 2) each one's own clip time, aligned by phase (both the
            reference time when one acts alone).
        box_center_m: (N, B, 3) the centres of the env's B boxes (``obstacles``;
            docs/objects.md); B = 0 without (the default when built in memory).
        box_force_n: (N, B, 3) the character's force on each box.
        hand_point_m: (N, B, 3) the hands on each box's face (their rest reach when off).
        hands_on_box: (N, B) the arms push each box.
        box_penetration_m: (N, B) how far the chest is inside each box (m).
    """

    meta: dict[str, Any]
    time_s: np.ndarray
    reference_time_s: np.ndarray
    phase_rad: np.ndarray
    com_pos_m: np.ndarray
    rot: np.ndarray
    lin_vel_mps: np.ndarray
    ang_vel_radps: np.ndarray
    foot_pos_m: np.ndarray
    foot_yaw_rad: np.ndarray
    contact: np.ndarray
    contact_points_m: np.ndarray
    contact_force_n: np.ndarray
    push_force_n: np.ndarray
    push_point_m: np.ndarray
    tracking_com_pos_m: np.ndarray
    tracking_rot: np.ndarray
    controller: np.ndarray
    blend_weight: np.ndarray
    clip_time_s: np.ndarray
    box_center_m: np.ndarray | None = None
    box_force_n: np.ndarray | None = None
    hand_point_m: np.ndarray | None = None
    hands_on_box: np.ndarray | None = None
    box_penetration_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.time_s)
        for name in _BOX_FIELDS:
            if getattr(self, name) is None:
                empty = np.zeros((n, 0, 3)) if name in _BOX_VECTORS else np.zeros((n, 0))
                if name == "hands_on_box":
                    empty = empty.astype(bool)
                object.__setattr__(self, name, empty)
        _check(self, "<in memory>")

    @property
    def num_steps(self) -> int:
        return len(self.time_s)

    @property
    def env_config(self) -> dict[str, Any]:
        """Every keyword of the env that recorded this rollout (``SRBTrackEnv.config()``)."""
        return self.meta["env"]["config"]

    @property
    def terrain_config(self) -> dict[str, Any]:
        """The terrain's config dict (``Terrain.config()``)."""
        return self.env_config["terrain"]

    @property
    def reference_anchor(self) -> str:
        """The env's ``reference_anchor`` ("world" or "body")."""
        return self.env_config["reference_anchor"]


#: Per-step shape of each array field after the leading N ("F": feet, "K": points per foot).
_SHAPES: dict[str, tuple[str | int, ...]] = {
    "time_s": (),
    "reference_time_s": (),
    "phase_rad": (),
    "com_pos_m": (3,),
    "rot": (3, 3),
    "lin_vel_mps": (3,),
    "ang_vel_radps": (3,),
    "foot_pos_m": ("F", 3),
    "foot_yaw_rad": ("F",),
    "contact": ("F",),
    "contact_points_m": ("F", "K", 3),
    "contact_force_n": ("F", "K", 3),
    "push_force_n": (3,),
    "push_point_m": (3,),
    "tracking_com_pos_m": (3,),
    "tracking_rot": (3, 3),
    "controller": (2,),
    "blend_weight": (),
    "clip_time_s": (2,),
    "box_center_m": ("B", 3),
    "box_force_n": ("B", 3),
    "hand_point_m": ("B", 3),
    "hands_on_box": ("B",),
    "box_penetration_m": ("B",),
}
_BOX_VECTORS = ("box_center_m", "box_force_n", "hand_point_m")
_BOX_FIELDS = (*_BOX_VECTORS, "hands_on_box", "box_penetration_m")
_ARRAYS = [f.name for f in fields(Rollout) if f.name != "meta"]
assert set(_SHAPES) == set(_ARRAYS)


def _check(rollout: Rollout, source: str) -> None:
    n = len(rollout.time_s)
    if n < 1:
        raise RolloutFormatError(f"{source}: the rollout has no steps")
    env = rollout.meta.get("env") if isinstance(rollout.meta, dict) else None
    config = env.get("config") if isinstance(env, dict) else None
    sizes = {
        "F": 2,
        "K": rollout.contact_points_m.shape[2] if rollout.contact_points_m.ndim == 4 else -1,
        "B": len(config.get("obstacles") or ()) if isinstance(config, dict) else 0,
    }
    for name in _ARRAYS:
        value = getattr(rollout, name)
        expected = (n, *(sizes.get(d, d) for d in _SHAPES[name]))
        if value.shape != expected:
            raise RolloutFormatError(
                f"{source}: field {name!r} has shape {value.shape}, expected {expected}"
            )
        if value.dtype != bool and not np.isfinite(value).all():
            step = int(np.flatnonzero(~np.isfinite(value.reshape(n, -1)).all(axis=1))[0])
            raise RolloutFormatError(f"{source}: field {name!r} has a NaN or inf at step {step}")
    for key in ("env", "motion", "dt_s", "controllers"):
        if key not in rollout.meta:
            raise RolloutFormatError(f"{source}: meta has no {key!r} entry")
    config = rollout.meta["env"].get("config") if isinstance(rollout.meta["env"], dict) else None
    if not isinstance(config, dict) or not {"terrain", "reference_anchor"} <= set(config):
        raise RolloutFormatError(
            f"{source}: meta 'env' has no 'config' with 'terrain' and 'reference_anchor'"
        )
    _check_controllers(rollout, source)
    for name in ("rot", "tracking_rot"):
        rot = getattr(rollout, name)
        error = np.abs(np.einsum("nji,njk->nik", rot, rot) - np.eye(3)).max(axis=(1, 2))
        det = np.linalg.det(rot)
        bad = np.flatnonzero((error > ROTATION_TOLERANCE) | (det < 0))
        if len(bad):
            raise RolloutFormatError(
                f"{source}: field {name!r} is not a rotation at step {int(bad[0])} "
                f"(max |R^T R - I| = {error[bad[0]]:.3g}, det = {det[bad[0]]:.3g})"
            )


def _check_controllers(rollout: Rollout, source: str) -> None:
    """The controller indices name entries of ``meta["controllers"]``; weights in [0, 1]."""
    count = len(rollout.meta["controllers"])
    if not ((rollout.controller >= 0).all() and (rollout.controller < count).all()):
        raise RolloutFormatError(
            f"{source}: field 'controller' names a controller outside the {count} of "
            "meta['controllers']"
        )
    if not ((rollout.blend_weight >= 0).all() and (rollout.blend_weight <= 1).all()):
        raise RolloutFormatError(f"{source}: field 'blend_weight' lies outside [0, 1]")


def save_rollout(path: str | Path, rollout: Rollout) -> Path:
    """Write ``rollout`` atomically; returns the path."""
    arrays = {name: getattr(rollout, name) for name in _ARRAYS}
    return save_npz(path, ROLLOUT_KIND, ROLLOUT_FORMAT_VERSION, rollout.meta, arrays)


def load_rollout(path: str | Path) -> Rollout:
    """Read and validate a rollout file.

    Raises:
        RolloutFormatError: not a rollout file, truncated or corrupt, another format
            version, a missing field, a wrong shape, a NaN, a rotation that is not one;
            the message names the file and the field.
        FileNotFoundError: no such file.
    """
    meta, contents = load_npz(path, ROLLOUT_KIND, ROLLOUT_FORMAT_VERSION, RolloutFormatError)
    missing = [name for name in _ARRAYS if name not in contents]
    if missing:
        raise RolloutFormatError(f"{path}: missing field(s) {missing}")
    rollout = Rollout.__new__(Rollout)
    for name in _ARRAYS:
        object.__setattr__(rollout, name, contents[name])
    object.__setattr__(rollout, "meta", meta)
    _check(rollout, str(path))
    return rollout
