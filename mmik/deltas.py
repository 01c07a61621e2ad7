"""Precomputed deltas between a baseline SRB rollout and the full-body reference (section 3).

Per phase bin (B bins over [0, 2 pi), bin b centred at 2 pi b / B):

* eq. 6, COM frame: the mean over the baseline's cycles of log(T_bar_t^-1 T_check(tau_t)),
  a twist [linear, angular] in the SRB frame, T_bar the baseline's SRB frame and
  T_check the reference's COM frame (its SRB frame) at the step's reference time, where
  the baseline's env tracked it (the rollout's ``tracking_com_pos_m``): for
  ``reference_anchor="body"`` horizontally at the SRB's own COM, so the SRB's drift from
  the clip's path, free in that mode, does not enter the average. The baseline must be
  on flat ground at height 0 without pushes (the deltas describe the clip's own motion).
* eq. 7, contact points: the mean of F(F_bar_t^j, f_bar_t^j)^-1 c_check^jk, the
  reference's contact points in the baseline's foot frames (heading at the foot
  position). The reference's points are taken on the pose x_bar that MMIK will track
  (the reference moved rigidly so that its COM frame is T_bar exp(Delta T), eq. 9), so
  the delta stays meaningful when the baseline drifts away from the reference's global
  path; for a baseline on the reference path it is the supplement's global c_check.
* eq. 8, centroidal velocity: the mean of Ad_{R_y^T}(I_f^-1 J_m x_dot_t - v_bar_t) in the
  baseline's heading frame R_y, x_dot_t the velocity of the reference as the baseline's
  env tracked it (the clip's pose moved rigidly onto the tracked COM frame, as eq. 6
  takes it), by central difference at frame t, so time-aligned with v_bar_t. Departure
  (measured on the run as first shipped, body anchor, 1.66x the clip's pace): the clip's own
  velocity at the baseline's reference times goes at pace x clip speed (5.9 m/s) where
  the SRB goes at its own (3.6 m/s), so Delta v carried 2.5 m/s (up to 5.4) that no
  full body standing on the SRB's feet can follow; and a backward difference against
  v_bar_t built half a frame's lag into every bin.

Lookups interpolate linearly between bin centres, periodically. A bin without samples
takes the periodic interpolation of its neighbours. Deltas are saved as ``.npz``
(atomic) with the identity of the motion they belong to.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from mmik.centroidal import centroidal_velocity
from mmik.frames import align_pose, foot_frame, heading_rotation, srb_frame
from mmik.fullbody_reference import FullBodyReference
from mmik.resample import resample_rollout
from srb_env.motion import Motion
from srb_env.npz_file import NpzFormatError, load_npz, save_npz
from srb_env.reference import ReferenceSRB, sample_reference
from srb_env.reference.contacts import boolean_runs
from srb_env.rollout_file import Rollout

DELTAS_KIND = "deltas"
DELTAS_FORMAT_VERSION = 1
DEFAULT_NUM_BINS = 32
DEFAULT_FPS = 30.0


class DeltasFormatError(NpzFormatError):
    """A deltas file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class DeltaSample:
    """Deltas at N phases.

    Attributes:
        com_frame: (N, 6) Delta T of eq. 6, twist [m, rad] in the SRB frame.
        contact_points_m: (N, F, K, 3) Delta c of eq. 7, in each foot's frame.
        centroidal_vel: (N, 6) Delta v of eq. 8, [m/s, rad/s] in the heading frame.
    """

    com_frame: np.ndarray
    contact_points_m: np.ndarray
    centroidal_vel: np.ndarray


@dataclass(frozen=True, eq=False)
class Deltas:
    """Per-phase-bin deltas (module docstring); B bins, F feet, K points per foot.

    Attributes:
        com_frame: (B, 6) eq. 6 twists.
        contact_points_m: (B, F, K, 3) eq. 7 points.
        centroidal_vel: (B, 6) eq. 8 velocities.
        samples: (B,) baseline steps averaged in each bin.
        dt_s: output frame time the velocities were taken at (MMIK must use the same).
        meta: ``motion`` (see ``mmik.identity.motion_meta``), ``baseline`` (its source).
    """

    com_frame: np.ndarray
    contact_points_m: np.ndarray
    centroidal_vel: np.ndarray
    samples: np.ndarray
    dt_s: float
    meta: dict[str, Any]

    @property
    def num_bins(self) -> int:
        return len(self.samples)

    def at(self, phase_rad: np.ndarray | float) -> DeltaSample:
        """The deltas at phases ``phase_rad`` (N,), interpolated between bin centres."""
        u = np.atleast_1d(np.asarray(phase_rad, dtype=float)) * self.num_bins / (2 * np.pi)
        b0 = np.floor(u).astype(int)
        w = u - b0
        b0 %= self.num_bins
        b1 = (b0 + 1) % self.num_bins

        def lerp(a: np.ndarray) -> np.ndarray:
            wb = w.reshape(-1, *([1] * (a.ndim - 1)))
            return (1 - wb) * a[b0] + wb * a[b1]

        return DeltaSample(
            lerp(self.com_frame), lerp(self.contact_points_m), lerp(self.centroidal_vel)
        )

    def without_com_and_velocity(self) -> Deltas:
        """The same deltas with Delta T and Delta v zero (section 6.3's "off"); Delta c
        is kept, since the swing feet's lift comes from it."""
        return dataclasses.replace(
            self,
            com_frame=np.zeros_like(self.com_frame),
            centroidal_vel=np.zeros_like(self.centroidal_vel),
            meta={**self.meta, "com_and_velocity": "off"},
        )


def phase_bin(phase_rad: np.ndarray, num_bins: int) -> np.ndarray:
    """(N,) index of the bin whose centre 2 pi b / B is nearest each phase."""
    return np.rint(np.asarray(phase_rad) * num_bins / (2 * np.pi)).astype(int) % num_bins


def bin_mean(values: np.ndarray, bins: np.ndarray, num_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin means of ``values`` (N, ...) and counts (B,); empty bins interpolated.

    Raises:
        ValueError: no values at all.
    """
    if len(values) == 0:
        raise ValueError("no samples to average")
    sums = np.zeros((num_bins, *values.shape[1:]))
    np.add.at(sums, bins, values)
    counts = np.bincount(bins, minlength=num_bins)
    full = np.flatnonzero(counts)
    means = sums[full] / counts[full].reshape(-1, *([1] * (values.ndim - 1)))
    flat = means.reshape(len(full), -1)
    every = np.arange(num_bins)
    filled = (
        np.stack([np.interp(every, full, col, period=num_bins) for col in flat.T], axis=1)
        if len(full) > 1
        else np.repeat(flat, num_bins, axis=0)
    )
    return filled.reshape(num_bins, *values.shape[1:]), counts


def check_baseline(baseline: Rollout, source: str) -> None:
    """Refuse a baseline that eq. 6-8 cannot average: one off flat ground at height 0 or
    under pushes (its deltas would carry the terrain or the pushes into every frame), or
    one that blends controllers (its reference times are not its clip's).

    Raises:
        ValueError: the terrain, the pushes or the blend, named.
    """
    terrain = baseline.terrain_config
    if terrain.get("kind") != "flat" or terrain.get("height_offset_m", 0.0) != 0.0:
        raise ValueError(
            f"{source}: a deltas baseline must be recorded on flat ground at height 0, "
            f"this one was on {terrain}"
        )
    if baseline.env_config.get("pushes") is not None or np.any(baseline.push_force_n):
        raise ValueError(f"{source}: a deltas baseline must be recorded without pushes")
    if np.any(baseline.controller) or np.any(baseline.blend_weight):
        raise ValueError(
            f"{source}: a deltas baseline must be one policy alone, this one blends controllers"
        )


#: A baseline must cover this many cycles of the reference (the issue's one that fell
#: after 0.8 cycles gave deltas that raised the contact error from 1.1 cm to 23 cm).
MIN_BASELINE_CYCLES = 2.0
#: A baseline whose COM ends lower than this share of the reference's lowest COM fell.
FALLEN_HEIGHT_SHARE = 0.6


def check_baseline_covers(baseline: Rollout, ref: ReferenceSRB, source: str) -> None:
    """Refuse a baseline that fell or is too short to average over the cycle.

    Raises:
        ValueError: it covers fewer than ``MIN_BASELINE_CYCLES`` cycles, or its COM ends
            below ``FALLEN_HEIGHT_SHARE`` of the reference's lowest COM (it fell).
    """
    tau = baseline.reference_time_s
    cycles = (tau[-1] - tau[0]) / ref.duration_s
    if ref.loop and cycles < MIN_BASELINE_CYCLES:
        raise ValueError(
            f"{source}: the baseline covers {cycles:.2f} cycles of {ref.name}; deltas need at "
            f"least {MIN_BASELINE_CYCLES} (did the policy fall? record a longer rollout)"
        )
    lowest = float(ref.com_pos_m[:, 2].min())
    end = float(baseline.com_pos_m[-1, 2])
    if end < FALLEN_HEIGHT_SHARE * lowest:
        raise ValueError(
            f"{source}: the baseline fell: its COM ends at {end:.2f} m, the reference's "
            f"lowest is {lowest:.2f} m; deltas from a fall would corrupt every frame"
        )


def compute_deltas(
    baseline: Rollout,
    motion: Motion,
    ref: ReferenceSRB,
    num_bins: int = DEFAULT_NUM_BINS,
    fps: float = DEFAULT_FPS,
    source: str = "<in memory>",
) -> Deltas:
    """Eq. 6-8 from a ``baseline`` rollout (several cycles) of ``motion``'s reference.

    The baseline is first resampled at ``fps`` (the velocities of eq. 8 are taken on
    that frame grid, as MMIK's are). The caller checks that the baseline matches the
    motion (``mmik.identity``).

    Raises:
        ValueError: fewer than 2 bins or 3 steps, a baseline off flat ground or under
            pushes (:func:`check_baseline`), one that fell or is short
            (:func:`check_baseline_covers`), or a phase bin left empty.
    """
    if num_bins < 2:
        raise ValueError(f"need at least 2 phase bins, got {num_bins}")
    check_baseline(baseline, source)
    check_baseline_covers(baseline, ref, source)
    dt = 1.0 / fps
    roll = resample_rollout(baseline, dt)
    if roll.num_steps < 3:
        raise ValueError(f"{source}: a baseline needs at least 3 steps at {fps} fps")
    model = motion.character.model
    data = model.createData()
    frame_ids = motion.character.contact_frame_ids()
    tau = roll.reference_time_s
    ref_now = sample_reference(ref, tau)
    q_ref = FullBodyReference(motion, ref).poses(tau)
    bins = phase_bin(roll.phase_rad, num_bins)
    n = roll.num_steps

    # Eq. 6: log of the relative transform, SRB frame, against the reference the env
    # tracked (with the body anchor, at the SRB's own horizontal position).
    srb = [srb_frame(roll.com_pos_m[t], roll.rot[t]) for t in range(n)]
    ref_com = [srb_frame(ref_now.com_pos_m[t], ref_now.rot[t]) for t in range(n)]
    tracked = [srb_frame(roll.tracking_com_pos_m[t], roll.tracking_rot[t]) for t in range(n)]
    logs = np.array([pin.log6(srb[t].actInv(tracked[t])).vector for t in range(n)])
    com_delta, counts = bin_mean(logs, bins, num_bins)
    gaps = [(s, k) for s, k, full in boolean_runs(counts > 0, True) if not full and k > 1]
    if gaps:
        # Neighbouring empty bins are a hole in the phase coverage (a short or fallen
        # baseline); a lone one between filled bins (frames per cycle fewer than bins)
        # is interpolated.
        start, length = max(gaps, key=lambda g: g[1])
        raise ValueError(
            f"{source}: phase bins {start}-{(start + length - 1) % num_bins} of {num_bins} "
            "hold no baseline step; use fewer --bins or a longer baseline"
        )

    # Eq. 7 and 8 on the pose x_bar MMIK tracks.
    partial = Deltas(
        com_delta,
        np.zeros((num_bins, *frame_ids.shape, 3)),
        np.zeros((num_bins, 6)),
        counts,
        dt,
        {},
    )
    dT = partial.at(roll.phase_rad).com_frame
    points = np.empty((n, *frame_ids.shape, 3))
    for t in range(n):
        target = srb[t] * pin.exp6(dT[t])
        x_bar = align_pose(q_ref[t], ref_com[t], target)
        pin.framesForwardKinematics(model, data, x_bar)
        for (j, k), fid in np.ndenumerate(frame_ids):
            foot = foot_frame(roll.foot_pos_m[t, j], roll.foot_yaw_rad[t, j])
            points[t, j, k] = foot.actInv(data.oMf[int(fid)].translation)
    point_delta, _ = bin_mean(points, bins, num_bins)
    track = np.array([align_pose(q_ref[t], ref_com[t], tracked[t]) for t in range(n)])
    vel = np.empty((n - 2, 6))
    for t in range(1, n - 1):  # eq. 8 against the tracked reference, time-aligned
        x_dot = (
            pin.difference(model, track[t], track[t + 1])
            - pin.difference(model, track[t], track[t - 1])
        ) / (2.0 * dt)
        cv = centroidal_velocity(model, data, track[t], x_dot)
        v_bar = np.concatenate([roll.lin_vel_mps[t], roll.ang_vel_radps[t]])
        heading = heading_rotation(roll.rot[t])
        vel[t - 1] = ((cv - v_bar).reshape(2, 3) @ heading).reshape(6)  # Ad_{R_y^T}
    vel_delta, _ = bin_mean(vel, bins[1:-1], num_bins)
    return Deltas(
        com_frame=com_delta,
        contact_points_m=point_delta,
        centroidal_vel=vel_delta,
        samples=counts,
        dt_s=dt,
        meta={"motion": baseline.meta.get("motion"), "baseline": source},
    )


def save_deltas(path: str | Path, deltas: Deltas) -> Path:
    """Write ``deltas`` atomically as ``.npz``; returns the path."""
    arrays = {
        "com_frame": deltas.com_frame,
        "contact_points_m": deltas.contact_points_m,
        "centroidal_vel": deltas.centroidal_vel,
        "samples": deltas.samples,
    }
    meta = {"dt_s": deltas.dt_s, **deltas.meta}
    return save_npz(path, DELTAS_KIND, DELTAS_FORMAT_VERSION, meta, arrays)


def load_deltas(path: str | Path) -> Deltas:
    """Read and validate a deltas file.

    Raises:
        DeltasFormatError: unreadable, another kind or version, a missing or malformed
            field; the message names the file and the field.
        FileNotFoundError: no such file.
    """
    meta, contents = load_npz(path, DELTAS_KIND, DELTAS_FORMAT_VERSION, DeltasFormatError)
    shapes = {"com_frame": (6,), "contact_points_m": None, "centroidal_vel": (6,), "samples": ()}
    for name, tail in shapes.items():
        if name not in contents:
            raise DeltasFormatError(f"{path}: missing field {name!r}")
        value = contents[name]
        if (tail is not None and value.shape[1:] != tail) or not np.isfinite(value).all():
            raise DeltasFormatError(f"{path}: field {name!r} has shape {value.shape} or a NaN")
    bins = len(contents["samples"])
    if any(len(contents[k]) != bins for k in shapes) or contents["contact_points_m"].ndim != 4:
        raise DeltasFormatError(f"{path}: fields disagree on the number of bins ({bins})")
    dt = meta.pop("dt_s", None)
    if not isinstance(dt, float) or not dt > 0:
        raise DeltasFormatError(f"{path}: meta 'dt_s' is {dt!r}, expected a time > 0")
    return Deltas(dt_s=dt, meta=meta, **contents)
