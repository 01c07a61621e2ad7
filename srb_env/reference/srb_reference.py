"""The reference single-rigid-body (SRB) motion of a full-body clip.

What the supplement's equations 1-8 read from: per frame, the centre of mass
(COM), an SRB orientation, their velocities, the composite inertia, and per foot
the contact state, ground position, heading and contact points.

SRB orientation. The SRB's angular velocity is the full body's *average*
angular velocity, omega = I_g^-1 h_g (the composite inertia's inverse times
the angular centroidal momentum, both from pinocchio's ``ccrba``), so that an
SRB carrying that orientation has the same angular momentum as the full body
(this is what the momentum-mapped IK of eq. 8-9 inverts). Integrating omega
gives the orientation up to a constant; we pick the constant body frame so that
the SRB's up axis is vertical and its x axis along the root's heading on average
over the clip. Integration drifts (the average angular velocity is not the
derivative of any one body's orientation), so over a loop the drift is removed
by a rotation that grows linearly in time from identity to the one that closes
the loop: R(t) = exp((t / T) phi) R_int(t), omega(t) = phi / T + exp((t / T) phi) omega_int(t).
Open clips (no loop) are not corrected. The drift removed is reported
(``loop_drift_deg``).

Turn. A loop may turn: one cycle then moves the clip by a rigid motion about the
vertical (``loop_closure``). Its turn theta is the yaw of R_int(T) (the integrated
average angular velocity over the cycle: the DeepMimic walk, run and jump give 1.3,
-8.5 and -6.5 degrees, a walk turned by a known 50 degrees a cycle 51.3); the closing
rotation is then taken relative to Rz(theta), so only the rest is drift. With
``turn="auto"`` (the default) a turn under ``min_turn_deg`` (10 degrees) a cycle is
played straight, as noise; ``"keep"`` keeps any turn, ``"straighten"`` none
(``ClipSettings``). The measured turn is reported either way (``turn_deg``).

Ground. Heights are measured from the clip's ground under the body and under each
foot over time (``ground``: a rolling low percentile, so that sloped or rising
floors and feet that never reach z = 0 are handled); the whole reference is
shifted so that the ground under the body is z = 0 at every frame. Contact
thresholds adapt to the clip unless fixed (``adapt_contacts``).

Feet. A foot's ground position is the mean of its contact points projected on
z = 0; its heading is the yaw of (toe - heel).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from srb_env.motion.motion import Motion, UniformFrames
from srb_env.reference.clip_settings import ClipSettings
from srb_env.reference.contacts import ContactParams, contact_intervals, detect_foot_contacts
from srb_env.reference.ground import contact_issues, ground_heights_m
from srb_env.reference.loop_closure import (
    cycle_translation_m,
    move_points,
    spread_seam_residual,
)
from srb_env.spatial import so3_exp, so3_log, yaw_matrix, yaw_of

#: Bump when the arrays or the method change, so that disk caches are rebuilt.
REFERENCE_VERSION = 3
#: Decimals the key's floats are rounded to (m, kg, rad: far below any change that
#: matters, far above the last bits in which library builds differ).
KEY_DECIMALS = 9


@dataclass(frozen=True, eq=False)
class ReferenceSRB(UniformFrames):
    """Reference SRB trajectory of one clip; arrays are per frame (T frames, F = 2 feet
    [left, right], K contact points per foot [toe ... heel]), world z-up, SI units.

    Attributes:
        name: motion name.
        key: hash of the inputs (motion, character, parameters, version).
        dt_s: frame time.
        loop: whether the clip loops (frame T-1 repeats frame 0, one cycle on).
        mass_kg: total mass m.
        com_pos_m: (T, 3) COM position.
        com_vel_mps: (T, 3) COM velocity.
        rot: (T, 3, 3) SRB orientation (body to world).
        ang_vel_radps: (T, 3) SRB angular velocity, world frame.
        inertia_body_kgm2: (T, 3, 3) composite inertia about the COM in the SRB frame.
        contact: (T, F) foot contact flags.
        foot_pos_m: (T, F, 3) foot ground positions (z = 0).
        foot_yaw_rad: (T, F) foot headings, unwrapped (continuous in time).
        contact_points_m: (T, F, K, 3) contact-point world positions of the
            recorded frames (not projected, not made periodic).
        contact_offsets_m: (F, K, 3) mean contact-point offsets from the foot position
            in the foot's heading frame, over stance frames (the SRB's foot geometry).
        cycle_offset_m: (3,) horizontal translation d of one cycle (zero for open
            clips); a cycle moves the clip by x -> Rz(cycle_yaw_rad) x + d
            (see ``loop_closure``).
        cycle_yaw_rad: the turn of one cycle about world z that playback keeps (zero
            for open and straight clips).
        turn_deg: the clip's measured turn: per cycle for a loop, over the clip for an
            open one (deg, positive to the left), kept or not.
        loop_drift_deg: orientation drift removed at the loop's closure (the rotation
            left once the kept turn is taken out).
        ground_height_m: (T,) estimated ground height under the body in the source clip
            (removed from every height; ``ground``).
        contact_params: the detector's thresholds in force (adapted to the clip unless
            fixed by its settings).
    """

    name: str
    key: str
    dt_s: float
    loop: bool
    mass_kg: float
    com_pos_m: np.ndarray
    com_vel_mps: np.ndarray
    rot: np.ndarray
    ang_vel_radps: np.ndarray
    inertia_body_kgm2: np.ndarray
    contact: np.ndarray
    foot_pos_m: np.ndarray
    foot_yaw_rad: np.ndarray
    contact_points_m: np.ndarray
    contact_offsets_m: np.ndarray
    cycle_offset_m: np.ndarray
    cycle_yaw_rad: float
    turn_deg: float
    loop_drift_deg: float
    ground_height_m: np.ndarray
    contact_params: ContactParams = field(default_factory=ContactParams)

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return len(self.com_pos_m)

    @property
    def mean_inertia_body_kgm2(self) -> np.ndarray:
        """(3, 3) time-averaged body-frame composite inertia: the SRB's constant inertia."""
        return self.inertia_body_kgm2.mean(axis=0)

    @property
    def frames_per_cycle(self) -> int:
        """Distinct frames of one cycle (T - 1 for a loop, T otherwise)."""
        return self.num_frames - 1 if self.loop else self.num_frames

    def intervals(self) -> list[np.ndarray]:
        """Per foot, (N, 2) [touch-down, touch-off] times in seconds."""
        return contact_intervals(self.contact, self.times_s, self.loop)

    def phase(self, t_s: np.ndarray | float) -> np.ndarray:
        """Phase psi in [0, 2 pi) of time ``t_s`` (looping clips wrap; open clips clamp)."""
        u = np.asarray(t_s, dtype=float) / self.duration_s
        u = u % 1.0 if self.loop else np.clip(u, 0.0, 1.0 - 1e-12)
        return 2 * np.pi * u

    def arrays(self) -> dict[str, np.ndarray]:
        """Every field as numpy arrays (for saving)."""
        out = {}
        for name, value in self.__dict__.items():
            if name == "contact_params":
                out.update({f"contact_params.{k}": np.asarray(v) for k, v in asdict(value).items()})
            else:
                out[name] = np.asarray(value)
        return out

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray]) -> ReferenceSRB:
        """Inverse of ``arrays``."""
        params = {
            k.split(".", 1)[1]: float(v) for k, v in data.items() if k.startswith("contact_params.")
        }
        fields = {k: v for k, v in data.items() if not k.startswith("contact_params.")}
        scalars = {
            "name": str,
            "key": str,
            "dt_s": float,
            "loop": bool,
            "mass_kg": float,
            "loop_drift_deg": float,
            "cycle_yaw_rad": float,
            "turn_deg": float,
        }
        kwargs = {k: (scalars[k](v) if k in scalars else np.asarray(v)) for k, v in fields.items()}
        return cls(**kwargs, contact_params=ContactParams(**params))


def as_settings(settings: ClipSettings | ContactParams | None) -> ClipSettings:
    """Clip settings from settings, fixed contact thresholds or None (the defaults)."""
    if isinstance(settings, ContactParams):
        return ClipSettings(**asdict(settings))
    return ClipSettings.from_dict(settings)


def _key_bytes(values: Any) -> bytes:
    """``values`` as float64 bytes rounded to ``KEY_DECIMALS`` (and -0 as 0): the same
    clip and character give the same key whatever numpy / pinocchio build read them
    (builds differ in the last bits of a parsed quaternion or a body's inertia)."""
    return (np.round(np.asarray(values, dtype=float), KEY_DECIMALS) + 0.0).tobytes()


def reference_key(motion: Motion, settings: ClipSettings | ContactParams | None) -> str:
    """Hash of everything the reference is computed from."""
    model = motion.character.model
    s = as_settings(settings)
    what = (s.height_threshold_m, s.speed_threshold_mps, s.min_duration_s, s.turn, s.min_turn_deg)
    h = hashlib.sha256()
    h.update(f"v{REFERENCE_VERSION}|{motion.name}|{motion.dt_s!r}|{motion.loop}|{what}".encode())
    h.update(_key_bytes(motion.q))
    for inertia, placement in zip(model.inertias, model.jointPlacements, strict=True):
        h.update(_key_bytes(inertia.toDynamicParameters()))
        h.update(_key_bytes(placement.homogeneous))
    for foot in motion.character.feet:
        h.update(repr(foot).encode())
        for frame in foot.contact_frames:
            h.update(_key_bytes(model.frames[model.getFrameId(frame)].placement.homogeneous))
    return h.hexdigest()[:16]


def _centroidal(motion: Motion) -> tuple[np.ndarray, ...]:
    """Per frame: COM (T,3), COM velocity (T,3), angular momentum h (T,3), I_g (T,3,3),
    root rotation (T,3,3) and contact-point positions (T,F,K,3), from pinocchio."""
    character = motion.character
    model, data = character.model, character.model.createData()
    frame_ids = character.contact_frame_ids()
    n, mass = motion.num_frames, character.mass_kg
    com, com_vel, ang_mom = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    inertia = np.empty((n, 3, 3))
    root_rot = np.empty((n, 3, 3))
    points = np.empty((n, *frame_ids.shape, 3))
    for i, (q, v) in enumerate(zip(motion.q, motion.v, strict=True)):
        pin.ccrba(model, data, q, v)  # fills data.com[0], data.hg, data.Ig (at the COM, world axes)
        com[i] = data.com[0]
        com_vel[i] = data.hg.linear / mass
        ang_mom[i] = data.hg.angular
        inertia[i] = data.Ig.inertia
        root_rot[i] = data.oMi[1].rotation
        pin.updateFramePlacements(model, data)
        for (f, k), frame_id in np.ndenumerate(frame_ids):
            points[i, f, k] = data.oMf[int(frame_id)].translation
    return com, com_vel, ang_mom, inertia, root_rot, points


def _upright_body_frame(rel_rot: np.ndarray, root_rot: np.ndarray) -> np.ndarray:
    """Constant R0 making R_rel(t) R0 upright and facing the root's heading on average."""
    up = np.einsum("tji,j->i", rel_rot, np.array([0.0, 0.0, 1.0]))
    up /= np.linalg.norm(up)
    yaw = yaw_of(root_rot)
    heading_world = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=1)
    fwd = np.einsum("tji,tj->i", rel_rot, heading_world)
    fwd -= up * (fwd @ up)
    fwd /= np.linalg.norm(fwd)
    return np.stack([fwd, np.cross(up, fwd), up], axis=1)


def _integrate(omega: np.ndarray, dt_s: float) -> np.ndarray:
    """(T, 3, 3) rotations R_rel(t) from integrating the angular velocity (midpoint rule)."""
    rel = np.empty((len(omega), 3, 3))
    rel[0] = np.eye(3)
    steps = so3_exp(0.5 * (omega[1:] + omega[:-1]) * dt_s)
    for i in range(1, len(omega)):
        rel[i] = steps[i - 1] @ rel[i - 1]
    return rel


def kept_turn_rad(turn_rad: float, loop: bool, settings: ClipSettings) -> float:
    """The turn a cycle keeps (rad): the measured one, or zero for an open clip, a
    straightened clip or (``turn="auto"``) one turning less than ``min_turn_deg``."""
    if not loop or settings.turn == "straighten":
        return 0.0
    if settings.turn == "auto" and abs(np.degrees(turn_rad)) < settings.min_turn_deg:
        return 0.0
    return float(turn_rad)


def _srb_orientation(
    omega: np.ndarray, root_rot: np.ndarray, dt_s: float, loop: bool, settings: ClipSettings
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Integrate the average angular velocity and close the loop under its kept turn.

    Returns:
        rotations (T, 3, 3), angular velocities (T, 3), the measured turn (rad: the yaw
        of R_rel(T)), the kept turn theta (rad) and the drift removed (deg).
    """
    rel = _integrate(omega, dt_s)
    turn = float(yaw_of(rel[-1]))
    kept = kept_turn_rad(turn, loop, settings)
    drift_deg = 0.0
    if loop:
        # A cycle turns by theta about z, so R(T) must equal Rz(theta) R(0):
        # E R_rel(T) = Rz(theta), E = Rz(theta) R_rel(T)^T.
        phi = so3_log(yaw_matrix(kept) @ rel[-1].T)
        drift_deg = float(np.degrees(np.linalg.norm(phi)))
        s = np.linspace(0.0, 1.0, len(omega))
        fix = so3_exp(s[:, None] * phi)
        rel = fix @ rel
        omega = phi / ((len(omega) - 1) * dt_s) + np.einsum("tij,tj->ti", fix, omega)
    rot = rel @ _upright_body_frame(rel, root_rot)
    return rot, omega, turn, kept, drift_deg


def measure_turn_rad(motion: Motion) -> float:
    """The clip's turn about world z (rad): per cycle for a loop, over the clip otherwise;
    the yaw of the integrated average angular velocity (module docstring)."""
    _, _, ang_mom, inertia, _, _ = _centroidal(motion)
    omega = np.linalg.solve(inertia, ang_mom[..., None])[..., 0]
    return float(yaw_of(_integrate(omega, motion.dt_s)[-1]))


def point_speeds(points: np.ndarray, dt_s: float, loop: bool) -> np.ndarray:
    """(T, ...) speed of each point: the slower of its backward and forward differences.

    A point that has just landed, or is about to lift off, counts as still on that
    frame (a central difference would blend in the swing's speed). Across a loop's
    seam, frame T-1 is frame 0 one cycle on; open clips repeat their end differences.
    """
    step = np.linalg.norm(np.diff(points, axis=0), axis=-1) / dt_s  # (T-1, ...)
    if loop:
        backward = np.concatenate([step[-1:], step])
        forward = np.concatenate([step, step[:1]])
    else:
        backward = np.concatenate([step[:1], step])
        forward = np.concatenate([step, step[-1:]])
    return np.minimum(backward, forward)


#: Threshold candidates of the adaptive contact detector, tried in this order (the
#: defaults first): heights 0.05-0.12 m at each speed 0.5, 0.75, 1.0 m/s.
ADAPTIVE_HEIGHTS_M = tuple(np.round(np.arange(0.05, 0.1201, 0.01), 3))
ADAPTIVE_SPEEDS_MPS = (0.5, 0.75, 1.0)


def adapt_contacts(
    heights_m: np.ndarray,
    speeds_mps: np.ndarray,
    com_vel_mps: np.ndarray,
    motion: Motion,
    settings: ClipSettings,
) -> tuple[np.ndarray, ContactParams]:
    """Contacts (T, F) and the thresholds found: the first candidate (fixed settings kept)
    whose schedule has no implausible flight or swing (``ground.contact_issues``); the
    defaults when none has."""
    heights = (settings.height_threshold_m,) if settings.height_threshold_m else ADAPTIVE_HEIGHTS_M
    speeds = (
        (settings.speed_threshold_mps,) if settings.speed_threshold_mps else ADAPTIVE_SPEEDS_MPS
    )
    first = None
    for speed in speeds:
        for height in heights:
            params = settings.contact_params(float(height), float(speed))
            contact = detect_foot_contacts(heights_m, speeds_mps, motion.dt_s, motion.loop, params)
            first = first or (contact, params)
            if not contact_issues(motion.name, contact, com_vel_mps, motion.dt_s, motion.loop):
                return contact, params
    return first


def _seam_targets(
    motion: Motion, yaw: float, com: np.ndarray, com_vel: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cycle translation d and the COM position and velocity of frame 0 moved by a
    cycle (what the last frame must become)."""
    shift = cycle_translation_m(motion, yaw)
    return shift, move_points(com[0], yaw, shift), yaw_matrix(yaw) @ com_vel[0]


def build_reference(
    motion: Motion, settings: ClipSettings | ContactParams | None = None
) -> ReferenceSRB:
    """Compute the reference SRB motion of a clip (no caching; see ``load_reference``).

    Args:
        motion: the full-body clip. For a loop, the SRB signals are made periodic
            under the cycle's rigid motion (see ``loop_closure``).
        settings: the clip's settings (contact thresholds, turn); fixed ``ContactParams``
            are taken as settings with those thresholds.
    """
    settings = as_settings(settings)
    com, com_vel, ang_mom, inertia_world, root_rot, points = _centroidal(motion)
    omega = np.linalg.solve(inertia_world, ang_mom[..., None])[..., 0]

    ground, foot_ground = ground_heights_m(points[..., 2], motion.dt_s, motion.loop)
    heights = points[..., 2] - foot_ground[:, :, None]
    # Speeds in the clip's own frame: the per-frame ground shift is no motion of the feet.
    speeds = point_speeds(points, motion.dt_s, motion.loop)
    com[:, 2] -= ground
    points[..., 2] -= ground[:, None, None]

    rot, omega, turn, yaw, drift_deg = _srb_orientation(
        omega, root_rot, motion.dt_s, motion.loop, settings
    )
    cycle_offset = np.zeros(3)
    if motion.loop:
        cycle_offset, com_last, vel_last = _seam_targets(motion, yaw, com, com_vel)
        com = spread_seam_residual(com, com_last)
        com_vel = spread_seam_residual(com_vel, vel_last)
    inertia_body = np.einsum("tji,tjk,tkl->til", rot, inertia_world, rot)

    contact, params = adapt_contacts(heights, speeds, com_vel, motion, settings)

    foot_pos = points.mean(axis=2)
    foot_pos[..., 2] = 0.0
    toe_to_heel = points[:, :, 0] - points[:, :, -1]
    foot_yaw = np.unwrap(np.arctan2(toe_to_heel[..., 1], toe_to_heel[..., 0]), axis=0)
    if motion.loop:
        foot_pos = spread_seam_residual(foot_pos, move_points(foot_pos[0], yaw, cycle_offset))
        foot_yaw = spread_seam_residual(foot_yaw, foot_yaw[0] + yaw)
    local = np.einsum("tfji,tfkj->tfki", yaw_matrix(foot_yaw), points - foot_pos[:, :, None])
    stance = contact[:, :, None, None]
    offsets = (local * stance).sum(axis=0) / np.maximum(stance.sum(axis=0), 1)
    no_stance = ~contact.any(axis=0)
    offsets[no_stance] = local[:, no_stance].mean(axis=0)

    return ReferenceSRB(
        name=motion.name,
        key=reference_key(motion, settings),
        dt_s=motion.dt_s,
        loop=motion.loop,
        mass_kg=motion.character.mass_kg,
        com_pos_m=com,
        com_vel_mps=com_vel,
        rot=rot,
        ang_vel_radps=omega,
        inertia_body_kgm2=inertia_body,
        contact=contact,
        foot_pos_m=foot_pos,
        foot_yaw_rad=foot_yaw,
        contact_points_m=points,
        contact_offsets_m=offsets,
        cycle_offset_m=cycle_offset,
        cycle_yaw_rad=yaw,
        turn_deg=float(np.degrees(turn)),
        loop_drift_deg=drift_deg,
        ground_height_m=ground,
        contact_params=params,
    )
