"""``srb-rollout``: run a policy and save the rollout file that ``mmik`` reads.

srb-rollout walk --seconds 10 -o out/walk_rollout.npz --video out/walk_srb.mp4
srb-rollout zero --env SRBTrack-Walk-v0 --env-kwargs '{"terrain": "heightfield"}' -o r.npz
srb-rollout walk_push --plan walk_run_walk.toml -o r.npz   # segments name controllers
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from tqdm import tqdm

from srb_env.spatial import heading_rad
from srb_env.wrappers import RolloutRecorder
from trainers.blended_policy import BlendedController, Controller, run_together
from trainers.envs import make_env
from trainers.policy import Policy
from trainers.video import FrameGrabber


def check_rollout_path(path: Path) -> None:
    """Raise ``ValueError`` unless ``path`` ends in ``.npz`` (numpy appends ``.npz`` to
    any other name, so the rollout would land in another file than the one named)."""
    if path.suffix != ".npz":
        raise ValueError(f"-o {path}: a rollout file's name must end in .npz (lower case)")


#: A segment's blend when its controller changes and it gives no ``blend_s`` (s).
DEFAULT_BLEND_S = 0.5
_SEGMENT_KEYS = {"heading_deg", "duration_s", "controller", "blend_s"}


@dataclass(frozen=True)
class PlanSegment:
    """One segment of a plan: for ``duration_s`` seconds, face ``heading_deg`` (degrees
    about world z, relative to the heading at the start; None: no command, the
    reference's heading) with the policy ``controller`` (None: the one before, the
    command line's for the first segment), blended in over ``blend_s`` seconds when it
    changes (0: a switch)."""

    heading_deg: float | None
    duration_s: float
    controller: str | None = None
    blend_s: float = DEFAULT_BLEND_S


def load_plan(path: Path) -> list[PlanSegment]:
    """A plan from a TOML file of ``[[segment]]`` tables: ``duration_s`` and optionally
    ``heading_deg``, ``controller`` (a policy name) and ``blend_s`` (docs/steering.md).

    Raises:
        ValueError: unreadable TOML, no segment, an unknown or missing key, a bad value,
            a ``blend_s`` that is negative, longer than its segment or where no
            controller changes (the file and the segment are named).
    """
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"--plan {path}: not a readable TOML file ({err})") from err
    unknown = sorted(set(data) - {"segment"})
    if unknown or not data.get("segment"):
        raise ValueError(f"--plan {path}: expected [[segment]] tables only, got {sorted(data)}")
    segments: list[PlanSegment] = []
    for i, table in enumerate(data["segment"]):
        segment = _segment(table, f"--plan {path}: segment {i}")
        before = segments[-1].controller if segments else None
        changes = segment.controller is not None and segment.controller != before and i > 0
        if "blend_s" in table and not changes:
            raise ValueError(
                f"--plan {path}: segment {i} has blend_s but changes no controller "
                "(give its controller, another than the segment before's)"
            )
        if segment.controller is None and segments:
            segment = PlanSegment(segment.heading_deg, segment.duration_s, before, segment.blend_s)
        segments.append(segment)
    return segments


def _segment(table: dict[str, Any], where: str) -> PlanSegment:
    """One ``[[segment]]`` table, its keys and values checked (``where`` names it)."""
    unknown = sorted(set(table) - _SEGMENT_KEYS)
    if unknown or "duration_s" not in table:
        raise ValueError(
            f"{where} needs duration_s and may have {sorted(_SEGMENT_KEYS - {'duration_s'})}; "
            f"got {sorted(table)}"
        )
    numbers = {k: table[k] for k in ("heading_deg", "duration_s", "blend_s") if k in table}
    for key, value in numbers.items():
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise ValueError(f"{where} {key} must be a finite number, got {value!r}")
    duration, blend = float(table["duration_s"]), float(table.get("blend_s", DEFAULT_BLEND_S))
    if duration <= 0:
        raise ValueError(f"{where} duration_s must be > 0, got {duration}")
    if blend < 0:
        raise ValueError(f"{where} blend_s must be >= 0 (0: a switch), got {blend}")
    if blend > duration:
        raise ValueError(f"{where} blend_s {blend} is longer than its duration_s {duration}")
    controller = table.get("controller")
    if controller is not None and (not isinstance(controller, str) or not controller):
        raise ValueError(f"{where} controller must be a policy name, got {controller!r}")
    heading = table.get("heading_deg")
    return PlanSegment(None if heading is None else float(heading), duration, controller, blend)


def plan_controllers(
    plan: list[PlanSegment], default: str, given: dict[str, Any], trust_pickle: bool = False
) -> tuple[list[PlanSegment], list[Controller]]:
    """The plan with every segment's controller named (``default`` up to the first one
    given), and its controllers in order of appearance, run together with the env
    keywords ``given`` for all of them (:func:`trainers.blended_policy.run_together`).

    Raises:
        ValueError: a controller that is no policy (the message lists the shipped ones),
            or controllers that cannot run together.
    """
    segments, names = [], []
    for segment in plan:
        name = segment.controller or default
        segments.append(dataclasses.replace(segment, controller=name))
        if name not in names:
            names.append(name)
    controllers = []
    for name in names:
        try:
            controllers.append(Controller.load(name, trust_pickle))
        except FileNotFoundError as err:
            raise ValueError(f"--plan: unknown controller {name!r}: {err}") from err
    return segments, run_together(controllers, given)


def segment_starts(plan: list[PlanSegment], policy_hz: float) -> dict[int, PlanSegment]:
    """The policy step at which each segment of ``plan`` starts, and the segment."""
    starts, begin = {}, 0.0
    for segment in plan:
        starts[round(begin * policy_hz)] = segment
        begin += segment.duration_s
    return starts


def _start_segment(
    segment: PlanSegment, env: Any, driver: BlendedController | None, start_heading_rad: float
) -> None:
    """Command the segment's heading and (with ``driver``) blend in its controller."""
    heading = segment.heading_deg
    env.set_command(None if heading is None else start_heading_rad + math.radians(heading))
    if driver is not None:
        driver.start(segment.controller, segment.blend_s)


def record_rollout(
    policy: Policy,
    env_id: str,
    env_kwargs: dict[str, Any],
    seconds: float,
    seed: int,
    video: FrameGrabber | None = None,
    plan: list[PlanSegment] | None = None,
    controllers: list[Controller] | None = None,
) -> tuple[RolloutRecorder, str | None]:
    """Run one episode of up to ``seconds`` (a plan's total with ``plan``); returns the
    recorder and why it ended early.

    With ``video``, the env renders and its frames are collected there. With ``plan``,
    the heading command follows its segments (a steered policy: trained with
    ``reference_anchor="root"`` and heading commands, docs/steering.md), and with
    ``controllers`` (:func:`plan_controllers`; the env is the first one's) so does the
    controller, blended in at each change (``trainers.blended_policy``).
    """
    if plan is not None:
        seconds = sum(segment.duration_s for segment in plan)
    kwargs = {**env_kwargs, "episode_s": seconds}
    if video is not None:
        kwargs["render_mode"] = "rgb_array"
    inner = make_env(env_id, kwargs)
    driver = None if controllers is None else BlendedController(inner.unwrapped, controllers)
    env = RolloutRecorder(inner, policy=policy.name, controllers=driver)
    obs, _ = env.reset(seed=seed)
    if driver is not None:
        driver.reset()
    base = env.unwrapped
    action_dim = env.action_space.shape[0]
    steps = round(seconds * base.policy_hz)
    start_heading = heading_rad(base.snapshot().rot)
    starts = segment_starts(plan or [], base.policy_hz)
    for step in tqdm(range(steps), unit="step", leave=False):
        if step in starts:
            _start_segment(starts[step], base, driver, start_heading)
        action = policy(obs, action_dim) if driver is None else driver(obs)
        obs, _, terminated, truncated, info = env.step(action)
        if driver is not None:
            driver.after_step()
        if video is not None:
            video.after_step(env, step)
        if terminated:
            return env, info.get("termination_reason")
        if truncated:
            break
    return env, None


class PlannedRollout(NamedTuple):
    """One episode run through a plan (:func:`record_plan`)."""

    recorder: RolloutRecorder
    #: why it ended early, None if it lasted the plan
    fell: str | None
    #: the plan with every segment's controller named
    plan: list[PlanSegment]
    #: its controllers in order of appearance, as they ran
    controllers: list[Controller]


def record_plan(
    plan: list[PlanSegment],
    default: str,
    given: dict[str, Any],
    seed: int,
    env_id: str | None = None,
    video: FrameGrabber | None = None,
    trust_pickle: bool = False,
) -> PlannedRollout:
    """Run one episode through ``plan``: its controllers (``default`` up to the first
    one named) run together with the env keywords ``given`` for all of them, in the
    first one's env (``env_id``: another), and the plan's segments command the heading
    instead of any training schedule of random commands.

    Raises:
        ValueError: as :func:`plan_controllers`.
    """
    given = {"heading_commands": None, **given}
    plan, controllers = plan_controllers(plan, default, given, trust_pickle)
    policy = controllers[0].policy
    env_id, env_kwargs = policy.env_for(env_id, given)
    recorder, fell = record_rollout(policy, env_id, env_kwargs, 0.0, seed, video, plan, controllers)
    return PlannedRollout(recorder, fell, plan, controllers)
