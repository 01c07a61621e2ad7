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
ROLLOUT_FORMAT_VERSION = 3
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


class RolloutFormatError(NpzFormatError):
    """A rollout file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class Rollout:
    """N recorded steps of an SRB simulation (world frame, z up, SI units).

    F = 2 feet [left, right], K contact points per foot [toe ... heel].

    Attributes:
        meta: JSON-compatible description: ``env`` (``id`` and ``config``, every keyword
            of the env as ``SRBTrackEnv.config()`` gives it), ``motion`` (``name``,
            ``source``, ``reference_key``, ``character``), ``policy`` (name or path, or
            None), ``dt_s`` (time between recorded steps).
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

    def __post_init__(self) -> None:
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
}
_ARRAYS = [f.name for f in fields(Rollout) if f.name != "meta"]
assert set(_SHAPES) == set(_ARRAYS)


def _check(rollout: Rollout, source: str) -> None:
    n = len(rollout.time_s)
    if n < 1:
        raise RolloutFormatError(f"{source}: the rollout has no steps")
    sizes = {
        "F": 2,
        "K": rollout.contact_points_m.shape[2] if rollout.contact_points_m.ndim == 4 else -1,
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
    for key in ("env", "motion", "dt_s"):
        if key not in rollout.meta:
            raise RolloutFormatError(f"{source}: meta has no {key!r} entry")
    config = rollout.meta["env"].get("config") if isinstance(rollout.meta["env"], dict) else None
    if not isinstance(config, dict) or not {"terrain", "reference_anchor"} <= set(config):
        raise RolloutFormatError(
            f"{source}: meta 'env' has no 'config' with 'terrain' and 'reference_anchor'"
        )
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
