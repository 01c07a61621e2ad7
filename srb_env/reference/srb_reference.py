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

Ground. Heights are measured from the clip's ground, estimated as the 10th
percentile over frames of the lowest contact point's height; the whole
reference is shifted so that this ground is z = 0.

Feet. A foot's ground position is the mean of its contact points projected on
z = 0; its heading is the yaw of (toe - heel).
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field

import numpy as np
import pinocchio as pin

from srb_env.motion.motion import Motion, UniformFrames
from srb_env.reference.contacts import ContactParams, contact_intervals, detect_foot_contacts
from srb_env.reference.loop_closure import cycle_displacement_m, spread_seam_residual
from srb_env.spatial import so3_exp, so3_log, yaw_matrix, yaw_of

#: Bump when the arrays or the method change, so that disk caches are rebuilt.
REFERENCE_VERSION = 2
GROUND_PERCENTILE = 10.0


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
        cycle_offset_m: (3,) horizontal displacement of one cycle (zero for open
            clips); a cycle is a pure translation (see ``loop_closure``).
        loop_drift_deg: orientation drift removed at the loop's closure.
        ground_height_m: estimated ground height in the source clip (removed).
        contact_params: the detector's thresholds.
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
    loop_drift_deg: float
    ground_height_m: float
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
            "ground_height_m": float,
        }
        kwargs = {k: (scalars[k](v) if k in scalars else np.asarray(v)) for k, v in fields.items()}
        return cls(**kwargs, contact_params=ContactParams(**params))


def reference_key(motion: Motion, params: ContactParams) -> str:
    """Hash of everything the reference is computed from."""
    model = motion.character.model
    h = hashlib.sha256()
    h.update(f"v{REFERENCE_VERSION}|{motion.name}|{motion.dt_s!r}|{motion.loop}|{params}".encode())
    h.update(np.ascontiguousarray(motion.q).tobytes())
    for inertia, placement in zip(model.inertias, model.jointPlacements, strict=True):
        h.update(np.asarray(inertia.toDynamicParameters()).tobytes())
        h.update(np.asarray(placement.homogeneous).tobytes())
    for foot in motion.character.feet:
        h.update(repr(foot).encode())
        for frame in foot.contact_frames:
            h.update(
                np.asarray(model.frames[model.getFrameId(frame)].placement.homogeneous).tobytes()
            )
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


def _srb_orientation(
    omega: np.ndarray, root_rot: np.ndarray, dt_s: float, loop: bool
) -> tuple[np.ndarray, np.ndarray, float]:
    """Integrate the average angular velocity (midpoint rule) and close the loop."""
    n = len(omega)
    rel = np.empty((n, 3, 3))
    rel[0] = np.eye(3)
    steps = so3_exp(0.5 * (omega[1:] + omega[:-1]) * dt_s)
    for i in range(1, n):
        rel[i] = steps[i - 1] @ rel[i - 1]
    drift_deg = 0.0
    if loop:
        # A cycle is a pure translation, so R(T) must equal R(0): E = R_rel(T)^T.
        phi = so3_log(rel[-1].T)
        drift_deg = float(np.degrees(np.linalg.norm(phi)))
        s = np.linspace(0.0, 1.0, n)
        fix = so3_exp(s[:, None] * phi)
        rel = fix @ rel
        omega = phi / ((n - 1) * dt_s) + np.einsum("tij,tj->ti", fix, omega)
    rot = rel @ _upright_body_frame(rel, root_rot)
    return rot, omega, drift_deg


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


def build_reference(motion: Motion, params: ContactParams | None = None) -> ReferenceSRB:
    """Compute the reference SRB motion of a clip (no caching; see ``load_reference``).

    Args:
        motion: the full-body clip. For a loop, the SRB signals are made periodic
            (see ``loop_closure``).
        params: contact detector thresholds (defaults: ``ContactParams()``).
    """
    params = params or ContactParams()
    com, com_vel, ang_mom, inertia_world, root_rot, points = _centroidal(motion)
    omega = np.linalg.solve(inertia_world, ang_mom[..., None])[..., 0]

    lowest = points[..., 2].min(axis=(1, 2))
    ground = float(np.percentile(lowest, GROUND_PERCENTILE))
    com[:, 2] -= ground
    points[..., 2] -= ground

    cycle_offset = cycle_displacement_m(motion) if motion.loop else np.zeros(3)
    if motion.loop:
        com = spread_seam_residual(com, com[0] + cycle_offset)
        com_vel = spread_seam_residual(com_vel, com_vel[0])
    rot, omega, drift_deg = _srb_orientation(omega, root_rot, motion.dt_s, motion.loop)
    inertia_body = np.einsum("tji,tjk,tkl->til", rot, inertia_world, rot)

    contact = detect_foot_contacts(
        points[..., 2],
        point_speeds(points, motion.dt_s, motion.loop),
        motion.dt_s,
        motion.loop,
        params,
    )

    foot_pos = points.mean(axis=2)
    foot_pos[..., 2] = 0.0
    toe_to_heel = points[:, :, 0] - points[:, :, -1]
    foot_yaw = np.unwrap(np.arctan2(toe_to_heel[..., 1], toe_to_heel[..., 0]), axis=0)
    if motion.loop:
        foot_pos = spread_seam_residual(foot_pos, foot_pos[0] + cycle_offset)
        foot_yaw = spread_seam_residual(foot_yaw, foot_yaw[0])
    local = np.einsum("tfji,tfkj->tfki", yaw_matrix(foot_yaw), points - foot_pos[:, :, None])
    stance = contact[:, :, None, None]
    offsets = (local * stance).sum(axis=0) / np.maximum(stance.sum(axis=0), 1)
    no_stance = ~contact.any(axis=0)
    offsets[no_stance] = local[:, no_stance].mean(axis=0)

    return ReferenceSRB(
        name=motion.name,
        key=reference_key(motion, params),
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
        loop_drift_deg=drift_deg,
        ground_height_m=ground,
        contact_params=params,
    )
