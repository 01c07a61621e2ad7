"""The simulation's configuration: a frozen record of everything that builds a
:class:`srb_env.sim.simulation.Simulation`, with its own JSON form."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from srb_env.objects import BoxSpec, obstacle_spec
from srb_env.reference.clip_settings import resolve_settings
from srb_env.sim.contact_qp import QP_SOLVERS, check_force_limit
from srb_env.sim.lqr_filter import DEFAULT_ALPHA
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from srb_env.sim.srb_sim import DEFAULT_KD, DEFAULT_KP, PdGains, pd_gains
from srb_env.terrain import make_terrain

#: The numeric fields: True must be > 0, False >= 0, None any finite value.
_NUMERIC_FIELDS = {
    "friction_mu": True,
    "gravity_mps2": False,
    "policy_hz": True,
    "sim_hz": True,
    "kp": False,
    "kd": False,
    "alpha": None,
    "capture_gain": False,
    "path_pull_m": False,
    "qp_yaw_weight": True,
    "takeoff_yaw_gain": False,
}

#: Values of ``reference_anchor``.
REFERENCE_ANCHORS = ("world", "body", "root")


class Steering(NamedTuple):
    """How the "root"-anchored reference is led towards a heading command: a lead of up
    to ``lead_deg`` (deg) ahead of the SRB's heading, only while the foot on the inside of
    the turn is planted if ``inside_stance`` (``SimConfig.steer_lead_deg``,
    ``steer_inside_stance``; a controller's own during a transition)."""

    lead_deg: float = 0.0
    inside_stance: bool = False


def pull_radius_m(reference_anchor: str, path_pull_m: float) -> float:
    """How far the tracked COM may lie horizontally from the SRB's (m) for a path pull
    of ``path_pull_m`` (``SimConfig.path_pull_m``): inf with the "world" and "root"
    anchors (the reference COM itself), the pull with "body".

    Raises:
        TypeError, ValueError: a pull that is not a finite number >= 0, or one > 0
            without the "body" anchor.
    """
    path_pull_m = _checked_number("path_pull_m", path_pull_m, False)
    if path_pull_m > 0 and reference_anchor != "body":
        raise ValueError(
            f"path_pull_m {path_pull_m} needs reference_anchor 'body' (got "
            f"{reference_anchor!r}): the 'world' anchor pulls without bound, 'root' "
            "follows the body"
        )
    return path_pull_m if reference_anchor == "body" else math.inf


def steering(lead_deg: float, inside_stance: bool = False) -> Steering:
    """A checked :class:`Steering`.

    Raises:
        TypeError, ValueError: a lead that is not a finite number >= 0, or
            ``inside_stance`` not a bool (named).
    """
    lead_deg = _checked_number("steer_lead_deg", lead_deg, False)
    if not isinstance(inside_stance, bool):
        raise TypeError(f"steer_inside_stance must be true or false, got {inside_stance!r}")
    return Steering(lead_deg, inside_stance)


def capture_s_per_sqrt_m(capture_gain: float, gravity_mps2: float) -> float:
    """The capture-point landing term's ``k / sqrt(g)`` (s/m^0.5) for ``capture_gain`` k
    (``SimConfig.capture_gain``; a controller's own during a transition), 0 for k = 0.

    Raises:
        TypeError, ValueError: k not a finite number >= 0, or k > 0 without gravity.
    """
    gain = _checked_number("capture_gain", capture_gain, False)
    if gain == 0.0:
        return 0.0
    if gravity_mps2 == 0:
        raise ValueError(
            "capture_gain needs gravity: the capture point is at infinity for gravity_mps2 = 0"
        )
    return gain / math.sqrt(gravity_mps2)


def terrain_config(terrain: str | dict[str, Any]) -> dict[str, Any]:
    """The canonical config dict (``Terrain.config()``) of a terrain given by kind name or
    by a ``{"kind": ..., **params}`` dict; the terrain is built once to validate it.

    Raises:
        ValueError: an unknown kind or parameter, a bad value, a dict without ``kind``.
        TypeError: neither a string nor a dict.
    """
    if isinstance(terrain, str):
        return make_terrain(terrain).config()
    if isinstance(terrain, dict):
        params = dict(terrain)
        if "kind" not in params:
            raise ValueError(f"terrain dict needs a 'kind' entry, got keys {sorted(params)}")
        return make_terrain(params.pop("kind"), **params).config()
    raise TypeError(
        f"terrain must be a kind name or a dict with 'kind', got {type(terrain).__name__}"
    )


def _checked_number(name: str, value: Any, positive: bool | None) -> float:
    """``value`` as a finite float, > 0 (``positive`` True), >= 0 (False) or any (None).

    Raises:
        TypeError, ValueError: not a number, or out of range (named).
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive is not None and not (value > 0 if positive else value >= 0):
        raise ValueError(f"{name} must be finite and {'>' if positive else '>='} 0, got {value}")
    return value


def checked_setting(name: str, value: Any) -> float:
    """A numeric :class:`SimConfig` field's value, checked as the config checks it (one
    set at run time: a controller's own during a transition).

    Raises:
        TypeError, ValueError: not a number, or out of the field's range (named).
    """
    return _checked_number(name, value, _NUMERIC_FIELDS[name])


@dataclass(frozen=True)
class SimConfig:
    """Everything the simulation is built from (SI units; see docs/environment.md).

    Attributes:
        motion: the clip: a DeepMimic clip name ("walk", "run", "jump", ...) or a motion
            file (DeepMimic ``.txt``/``.json`` or ``.bvh``).
        clip: the clip's settings (:class:`srb_env.reference.clip_settings.ClipSettings`:
            contact thresholds, scale, trim, loop, turn), given as a dict; the clip's
            sidecar JSON is merged in, and every setting is stored, as in force.
        terrain: the terrain's config dict (``{"kind": ..., **params}``); a kind name is
            accepted and expanded.
        friction_mu: friction coefficient of the contact pyramids, > 0.
        gravity_mps2: magnitude of gravity along -z (m/s^2), >= 0.
        policy_hz: control (policy step) rate (Hz), > 0.
        sim_hz: QP simulation rate (Hz), an integer multiple of ``policy_hz``.
        kp: PD stiffness towards the reference pose (1/s^2), >= 0.
        kd: PD damping towards the target velocity (1/s), >= 0.
        kp_yaw, kd_yaw: the PD law's stiffness (1/s^2) and damping (1/s) of its yaw row
            alone (the world z rotation), >= 0, or None (the default): ``kp``, ``kd``.
            A stiffer yaw turns a steered body towards its command faster and keeps it
            from swaying about it, while the rows that balance it stay as they were
            (docs/steering.md, "Stiffer yaw").
        alpha: LQR filter strength of the swing feet (supplement: 8).
        reference_anchor: where the PD law, the feet and the reward put the reference:
            "world" (where the clip puts it: the SRB is pulled back to the clip's path),
            "body" (its COM horizontally at the SRB's own COM: height, orientation and
            velocities tracked; docs/training.md) or "root" (the authors' arrangement:
            every policy step the whole reference is turned and shifted about z so that
            its SRB two clip frames back lies on the simulated SRB two clip frames back;
            nothing ties the SRB to the clip's heading or path, so it can be steered).
        steer_lead_deg: with the "root" anchor and a heading command, the reference is
            turned towards the command by up to this angle ahead of the SRB's heading
            (deg, >= 0), so the PD law itself turns the body along; 0: the command acts
            through the policy and the reward only (docs/steering.md).
        steer_inside_stance: with ``steer_lead_deg``, the lead turns the reference only
            while the foot on the inside of the turn (the left one for a turn to the left)
            is planted: the body pivots over that foot, so the trailing stance foot is
            not left on the far side of the other one as the body turns past it
            (docs/steering.md, "Turning over the inside foot"). Only with the "root" anchor
            and a lead > 0.
        path_pull_m: with the "body" anchor, how far the tracked COM may lie horizontally
            from the SRB's, towards the reference COM (m, >= 0): the PD law pulls a
            drifted SRB back to the clip's path as the world anchor does within that
            length and by at most ``kp * path_pull_m`` (m/s^2) beyond it, where the world
            anchor's pull grows without bound (docs/robustness.md, "A pull to the clip's
            path"). 0, the default, is the body anchor as before; only with "body".
        capture_gain: k of a capture-point term added to every swing foot's landing goal,
            ``k (v - v_hat)_xy sqrt(h_hat / g)`` (m; v and v_hat the simulated and tracked
            COM velocities, h_hat the reference COM height): a foot lands further along
            the direction the body is pushed, where a linear inverted pendulum would
            come to rest (docs/robustness.md, "Capture-point landing"). >= 0; 0, the
            default, is eq. 1 as printed.
        max_normal_force_n: the largest normal force a contact point takes (N; 2 points a
            foot), or None (the default) for no limit, the supplement's QP: a leg cannot
            press without bound (docs/robustness.md, "A bounded leg force").
        qp_yaw_weight: the weight of the yaw (world z angular) acceleration error in the
            contact QP's cost relative to the other five components, > 0; 1, the default,
            is the supplement's cost. Below 1 the feet spend less friction fighting the
            spin of an off-centre shove and more holding the body up
            (docs/robustness.md, "Weighing the spin less").
        takeoff_yaw_gain: c of the take-off yaw rule (ours; docs/steering.md, "Results:
            the shipped `run_steer`"): while a foot is planted, the PD law's target yaw
            rate is ``(1 - c) w_ref + c wrap(yaw_ref(t_td) - yaw) / (t_td - tau)``, the
            rate that brings the SRB's heading to the reference's at the next touch-down
            t_td, so a stance sends the body into a flight turning the right way. >= 0;
            0, the default, is the PD law as printed.
        qp_solver: the contact QP's solver: "osqp" (the solver of record) or "box" (the
            exact compiled solver, docs/box-qp.md; each policy step then runs as one
            compiled call, docs/simulation.md).
        obstacles: objects beside the SRB, each a :class:`srb_env.objects.BoxSpec` or its
            dict (``{"kind": "box", "mass_kg": ..., ...}``, docs/objects.md); placed at
            each reset ahead of the SRB.

    Raises:
        ValueError: a bad value; the message names the field and the valid choices.
    """

    motion: str = "walk"
    clip: dict[str, Any] = field(default_factory=dict)
    terrain: dict[str, Any] = field(default_factory=lambda: {"kind": "flat"})
    friction_mu: float = 1.0
    gravity_mps2: float = STANDARD_GRAVITY
    policy_hz: float = 60.0
    sim_hz: float = 120.0
    kp: float = DEFAULT_KP
    kd: float = DEFAULT_KD
    kp_yaw: float | None = None
    kd_yaw: float | None = None
    alpha: float = DEFAULT_ALPHA
    reference_anchor: str = "world"
    steer_lead_deg: float = 0.0
    steer_inside_stance: bool = False
    path_pull_m: float = 0.0
    capture_gain: float = 0.0
    max_normal_force_n: float | None = None
    qp_yaw_weight: float = 1.0
    takeoff_yaw_gain: float = 0.0
    qp_solver: str = "osqp"
    obstacles: tuple[BoxSpec, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.motion, Path):
            object.__setattr__(self, "motion", str(self.motion))
        if not isinstance(self.motion, str):
            raise TypeError(f"motion must be a clip name or a path, got {self.motion!r}")
        object.__setattr__(self, "terrain", terrain_config(self.terrain))
        if not isinstance(self.obstacles, list | tuple):
            raise TypeError(f"obstacles must be a list of dicts, got {self.obstacles!r}")
        object.__setattr__(self, "obstacles", tuple(obstacle_spec(o) for o in self.obstacles))
        object.__setattr__(self, "clip", resolve_settings(self.motion, self.clip)[0].to_dict())
        self._check_numbers()
        substeps = self.sim_hz / self.policy_hz
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(
                f"sim_hz ({self.sim_hz}) must be an integer multiple of policy_hz "
                f"({self.policy_hz})"
            )
        self._check_anchor_settings()
        capture_s_per_sqrt_m(self.capture_gain, self.gravity_mps2)
        if self.qp_solver not in QP_SOLVERS:
            raise ValueError(f"qp_solver {self.qp_solver!r}: choose one of {QP_SOLVERS}")
        check_force_limit(self.max_normal_force_n)
        if self.max_normal_force_n is not None:
            object.__setattr__(self, "max_normal_force_n", float(self.max_normal_force_n))

    def _check_anchor_settings(self) -> None:
        """The anchor a valid choice, and the settings that need a given anchor with it."""
        if self.reference_anchor not in REFERENCE_ANCHORS:
            raise ValueError(
                f"reference_anchor {self.reference_anchor!r}: choose one of {REFERENCE_ANCHORS}"
            )
        pull_radius_m(self.reference_anchor, self.path_pull_m)
        if self.steer_inside_stance and (
            self.reference_anchor != "root" or self.steer_lead_deg == 0
        ):
            raise ValueError(
                "steer_inside_stance gates the steer lead: it needs reference_anchor 'root' "
                f"and steer_lead_deg > 0 (got {self.reference_anchor!r}, {self.steer_lead_deg})"
            )

    def _check_numbers(self) -> None:
        """Every numeric field a finite float in its range (named when not)."""
        for name, positive in _NUMERIC_FIELDS.items():
            object.__setattr__(self, name, _checked_number(name, getattr(self, name), positive))
        for name in ("kp_yaw", "kd_yaw"):  # optional: None follows kp, kd
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _checked_number(name, value, False))
        # the steer lead and its gate, checked as at run time (set_steering)
        lead = steering(self.steer_lead_deg, self.steer_inside_stance)
        object.__setattr__(self, "steer_lead_deg", lead.lead_deg)

    @property
    def pd_gains(self) -> PdGains:
        """The PD law's gains: ``kp``, ``kd``, the clamp, and the yaw row's."""
        return pd_gains(self.kp, self.kd, self.kp_yaw, self.kd_yaw)

    @property
    def steering(self) -> Steering:
        """The steer lead and its gate (:class:`Steering`)."""
        return Steering(self.steer_lead_deg, self.steer_inside_stance)

    @property
    def pull_radius_m(self) -> float:
        """How far the tracked COM may lie horizontally from the SRB's (m):
        :func:`pull_radius_m` of the anchor and ``path_pull_m``."""
        return pull_radius_m(self.reference_anchor, self.path_pull_m)

    @property
    def capture_s_per_sqrt_m(self) -> float:
        """``capture_gain / sqrt(g)`` (s/m^0.5): the capture term's time per square root
        of the COM height (0 without the term)."""
        return capture_s_per_sqrt_m(self.capture_gain, self.gravity_mps2)

    @property
    def substeps(self) -> int:
        """QP steps per policy step."""
        return round(self.sim_hz / self.policy_hz)

    @property
    def dt_s(self) -> float:
        """One QP step (s)."""
        return 1.0 / self.sim_hz

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-compatible values; ``SimConfig(**to_dict())`` is equal."""
        values = dataclasses.asdict(self)
        values["obstacles"] = [o.to_dict() for o in self.obstacles]
        return values

    def replace(self, **changes: Any) -> SimConfig:
        """A copy with ``changes`` applied and validated.

        Raises:
            ValueError: an unknown field (the valid ones are listed) or a bad value.
        """
        unknown = sorted(set(changes) - {f.name for f in dataclasses.fields(self)})
        if unknown:
            raise ValueError(f"unknown simulation setting(s) {unknown}")
        return dataclasses.replace(self, **changes)
