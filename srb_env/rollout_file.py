"""The rollout file: what an SRB simulation did, step by step; the input of ``mmik``.

A versioned ``.npz`` holding one array per field of ``Rollout`` plus a JSON ``meta``
entry (format version, the env's configuration including its terrain, the reference
motion's identity and the policy). Written atomically; ``load_rollout`` checks the
version, the presence, shapes and finiteness of every array, and names the file and
the field in its errors.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from srb_env.atomic import atomic_path
from srb_env.motion.motion import Motion
from srb_env.reference.srb_reference import ReferenceSRB

ROLLOUT_FORMAT_VERSION = 1


def motion_meta(motion: Motion, ref: ReferenceSRB) -> dict[str, Any]:
    """The ``meta["motion"]`` entry identifying the clip a rollout tracked: ``name``,
    ``source`` (the file it was read from), ``reference_key`` (``ReferenceSRB.key``) and
    ``character`` (``Character.name``); ``mmik`` refuses a rollout that does not match."""
    return {
        "name": motion.name,
        "source": motion.source,
        "reference_key": ref.key,
        "character": motion.character.name,
    }


class RolloutFormatError(ValueError):
    """A rollout file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True, eq=False)
class Rollout:
    """N recorded steps of an SRB simulation (world frame, z up, SI units).

    F = 2 feet [left, right], K contact points per foot [toe ... heel].

    Attributes:
        meta: JSON-compatible description: ``env`` (the env's keywords, ``terrain``
            as its config dict), ``motion`` (``name``, ``source``, ``reference_key``,
            ``character``), ``policy`` (name or path, or None), ``dt_s`` (time between
            recorded steps).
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

    def __post_init__(self) -> None:
        _check(self, "<in memory>")

    @property
    def num_steps(self) -> int:
        return len(self.time_s)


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


def save_rollout(path: str | Path, rollout: Rollout) -> Path:
    """Write ``rollout`` atomically; returns the path."""
    path = Path(path)
    meta = {"format_version": ROLLOUT_FORMAT_VERSION, **rollout.meta}
    arrays = {name: getattr(rollout, name) for name in _ARRAYS}
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **arrays)
    return path


def load_rollout(path: str | Path) -> Rollout:
    """Read and validate a rollout file.

    Raises:
        RolloutFormatError: not a rollout file, truncated or corrupt, another format
            version, a missing field, a wrong shape, a NaN; the message names the file
            and the field.
        FileNotFoundError: no such file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such rollout file")
    try:
        with np.load(path, allow_pickle=False) as data:
            contents = {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
        raise RolloutFormatError(f"{path}: not a readable rollout file ({err})") from err
    if "meta" not in contents:
        raise RolloutFormatError(f"{path}: no 'meta' entry: not a rollout file")
    try:
        meta = json.loads(str(contents.pop("meta")))
    except json.JSONDecodeError as err:
        raise RolloutFormatError(f"{path}: field 'meta' is not JSON ({err})") from err
    version = meta.pop("format_version", None)
    if version != ROLLOUT_FORMAT_VERSION:
        raise RolloutFormatError(
            f"{path}: rollout format version {version!r}; this srb-track reads version "
            f"{ROLLOUT_FORMAT_VERSION}"
        )
    missing = [name for name in _ARRAYS if name not in contents]
    if missing:
        raise RolloutFormatError(f"{path}: missing field(s) {missing}")
    rollout = Rollout.__new__(Rollout)
    for name in _ARRAYS:
        object.__setattr__(rollout, name, contents[name])
    object.__setattr__(rollout, "meta", meta)
    _check(rollout, str(path))
    return rollout
