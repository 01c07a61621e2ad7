"""``load_clip``: a clip file read, cut, looped and turned as its settings say, with its
reference SRB motion, and the messages saying what was chosen automatically.

Every reader of a clip goes through here (``srb-ref``, the env's simulation, ``mmik``),
so the settings (:class:`srb_env.reference.clip_settings.ClipSettings`) act the same way
everywhere. In order:

1. **Read** the file (BVH ``scale``).
2. **Trim**: ``trim_start`` / ``trim_end`` frames; by default a leading rest pose is
   dropped: frames whose COM jumps faster than ``REST_POSE_SPEED_MPS`` to the next (a
   CMU take's T-pose frame 0 gave 6.1 m/s).
3. **Loop** (``loop``): "auto" keeps a file's loop; an open clip that starts and ends at
   rest with at least ``MIN_STRIDES`` strides in between (a start-walk-stop take) has
   one stride cut out of its moving part and looped (:func:`pick_cycle`), since the
   open take itself did not learn (issue 15: survival 0-0.4 in 1.55e6 samples); other
   open clips stay open. "open" trains on the whole take, "cycle" always cuts. An open
   clip's episodes start in its moving part (``Clip.reset_window_s``): a reset into
   the final standing pose survives without a policy and teaches nothing.
4. **Straighten** (``turn="straighten"``): the measured turn is undone by turning the
   root back progressively (``transform.turn_progressively``).
5. The **reference** (contacts, ground, loop closure), cached.
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from srb_env.motion.loading import load_motion
from srb_env.motion.motion import Motion
from srb_env.motion.transform import cut_loop, trim_frames, turn_progressively
from srb_env.reference.cache import load_reference
from srb_env.reference.clip_settings import ClipSettings, resolve_settings
from srb_env.reference.contacts import boolean_runs
from srb_env.reference.ground import contact_issues
from srb_env.reference.srb_reference import ReferenceSRB, measure_turn_rad

#: A COM faster than the clip's median by this between two of the first frames marks a
#: rest pose (m/s).
REST_POSE_SPEED_MPS = 3.0
#: At most this many leading frames are dropped as a rest pose.
MAX_REST_FRAMES = 5
#: "At rest": smoothed horizontal COM speed below this fraction of its 90th percentile.
REST_FRACTION = 0.3
SMOOTHING_S = 0.5
#: Strides (left touch-downs to left touch-downs) the moving part must hold for "auto"
#: to cut a cycle.
MIN_STRIDES = 3


@dataclass(frozen=True, eq=False)
class Clip:
    """A clip as used: its motion (cut, looped, turned as set), reference and settings.

    Attributes:
        motion: the full-body clip (``motion.source`` is the file).
        ref: its reference SRB motion.
        settings: the settings in force (sidecar and explicit ones merged).
        messages: what was chosen automatically (trim, loop), for the user.
        warnings: implausible contacts, naming frames (``ground.contact_issues``).
        reset_window_s: (start, end) reference times episodes start between: the whole
            cycle of a loop; an open clip's moving part, its resting ends excluded.
    """

    motion: Motion
    ref: ReferenceSRB
    settings: ClipSettings
    messages: tuple[str, ...]
    warnings: tuple[str, ...]
    reset_window_s: tuple[float, float]


def _com_m(motion: Motion, frames: int) -> np.ndarray:
    """(frames, 3) pinocchio COM of the first ``frames`` frames."""
    model = motion.character.model
    data = model.createData()
    return np.stack([pin.centerOfMass(model, data, q).copy() for q in motion.q[:frames]])


def rest_pose_frames(motion: Motion) -> int:
    """Leading frames of an open clip to drop as a rest pose: those followed by a COM jump
    faster, by ``REST_POSE_SPEED_MPS``, than the clip's median COM speed over its first
    ``4 MAX_REST_FRAMES`` frames (a loop keeps every frame: frame 0 is in its cycle)."""
    if motion.loop:
        return 0
    com = _com_m(motion, min(motion.num_frames, 4 * MAX_REST_FRAMES))
    speed = np.linalg.norm(np.diff(com, axis=0), axis=1) / motion.dt_s
    fast = np.flatnonzero(speed[:MAX_REST_FRAMES] > np.median(speed) + REST_POSE_SPEED_MPS)
    return int(fast[-1] + 1) if fast.size else 0


def _trim(motion: Motion, settings: ClipSettings, messages: list[str]) -> Motion:
    start = settings.trim_start
    if start is None:
        start = rest_pose_frames(motion)
        if start:
            messages.append(
                f"{motion.name}: dropped {start} leading rest-pose frame(s) (the COM jumps "
                f"faster than {REST_POSE_SPEED_MPS} m/s from them; set clip trim_start=0 to keep)"
            )
    return trim_frames(motion, start, settings.trim_end)


def moving_part(ref: ReferenceSRB) -> tuple[int, int]:
    """First and last frame of an open clip's moving part: the longest run where the
    horizontal COM speed, averaged over ``SMOOTHING_S``, is above ``REST_FRACTION`` of its
    90th percentile."""
    speed = np.linalg.norm(ref.com_vel_mps[:, :2], axis=1)
    width = max(1, round(SMOOTHING_S / ref.dt_s))
    smooth = np.convolve(speed, np.ones(width) / width, mode="same")
    fast = smooth > REST_FRACTION * np.percentile(smooth, 90)
    runs = [r for r in boolean_runs(fast, False) if r[2]]
    if not runs:  # never moving: all of it
        return 0, ref.num_frames - 1
    start, length, _ = max(runs, key=lambda r: r[1])
    return start, start + length - 1


def pick_cycle(motion: Motion, ref: ReferenceSRB) -> tuple[int, int] | None:
    """The stride to loop of an open clip: between two consecutive left touch-downs inside
    its moving part with one right touch-down between them, the pair whose poses (joint
    angles, root height) and COM velocities differ least;
    None when the moving part holds fewer than ``MIN_STRIDES`` strides."""
    first, last = moving_part(ref)
    touchdowns = [round(t / ref.dt_s) for t, _ in ref.intervals()[0]]
    inside = [f for f in touchdowns if first <= f <= last and f > 0]
    if len(inside) < MIN_STRIDES + 1:
        return None
    right = np.array([round(t / ref.dt_s) for t, _ in ref.intervals()[1]])
    best, pick = np.inf, None
    for a, b in itertools.pairwise(inside):
        # A stride is two steps: exactly one right touch-down in between, else a shuffle.
        if np.count_nonzero((right > a) & (right < b)) != 1:
            continue
        joints = np.linalg.norm(motion.q[a, 7:] - motion.q[b, 7:])
        height = abs(motion.q[a, 2] - motion.q[b, 2]) * 10.0
        speed = np.linalg.norm(ref.com_vel_mps[a] - ref.com_vel_mps[b])
        cost = joints + height + speed
        if cost < best:
            best, pick = cost, (a, b)
    return pick


def _loop(motion: Motion, settings: ClipSettings, messages: list[str]) -> Motion:
    choice = settings.loop
    if choice == "loop":
        return dataclasses.replace(motion, loop=True)
    if choice == "open" or (choice == "auto" and motion.loop):
        return dataclasses.replace(motion, loop=False) if choice == "open" else motion
    ref = load_reference(motion, settings)
    first, last = moving_part(ref)
    if choice == "auto" and not (0 < first and last < motion.num_frames - 1):
        return motion  # moving at an end: not a start-walk-stop take
    pick = pick_cycle(motion, ref)
    if pick is None:
        if choice == "cycle":
            raise ValueError(
                f"{motion.source}: loop 'cycle': the moving part holds fewer than "
                f"{MIN_STRIDES} strides to choose one from"
            )
        return motion
    a, b = pick
    messages.append(
        f"{motion.name}: an open take that starts and ends at rest: looping the stride of "
        f"frames {a}-{b} ({a * motion.dt_s:.2f}-{b * motion.dt_s:.2f} s) from its moving "
        f"part ({first * motion.dt_s:.2f}-{last * motion.dt_s:.2f} s); set clip "
        "loop='open' to train on the whole take"
    )
    return cut_loop(motion, a, b, f"{motion.name}-cycle")


def load_clip(
    spec: str | Path,
    settings: dict | ClipSettings | None = None,
    use_cache: bool = True,
) -> Clip:
    """Read clip ``spec`` (a DeepMimic clip name or a file) as its settings say (module
    docstring). ``settings`` override the sidecar's key by key.

    Raises:
        MotionFormatError, FileNotFoundError: an unreadable clip.
        ValueError: a bad setting (named), or a trim or cycle that cannot be made.
    """
    resolved, sidecar = resolve_settings(spec, settings)
    messages = [f"{spec}: settings from {sidecar}"] if sidecar else []
    kwargs = {"scale": resolved.scale} if Path(str(spec)).suffix.lower() == ".bvh" else {}
    return prepare_clip(load_motion(spec, **kwargs), resolved, use_cache, messages)


def prepare_clip(
    motion: Motion,
    settings: ClipSettings | None = None,
    use_cache: bool = True,
    messages: list[str] | None = None,
) -> Clip:
    """Steps 2-5 of the module docstring on a motion already read (``load_clip`` reads)."""
    resolved = settings or ClipSettings()
    messages = list(messages or [])
    motion = _trim(motion, resolved, messages)
    motion = _loop(motion, resolved, messages)
    if resolved.turn == "straighten":
        turn = measure_turn_rad(motion)
        motion = turn_progressively(motion, -turn / motion.duration_s, name=motion.name)
        messages.append(f"{motion.name}: straightened (it turned {np.degrees(turn):+.1f} deg)")
    motion = dataclasses.replace(motion, clip_settings=resolved.to_dict())
    ref = load_reference(motion, resolved, use_cache=use_cache)
    warnings = contact_issues(motion.name, ref.contact, ref.com_vel_mps, ref.dt_s, ref.loop)
    window = (0.0, ref.duration_s)
    if not ref.loop:
        first, last = moving_part(ref)
        window = (first * ref.dt_s, last * ref.dt_s)
        if first > 0 or last < ref.num_frames - 1:
            messages.append(
                f"{motion.name}: open clip: episodes start in its moving part "
                f"{window[0]:.2f}-{window[1]:.2f} s (its resting ends excluded)"
            )
    return Clip(motion, ref, resolved, tuple(messages), tuple(warnings), window)


_ANNOUNCED: set[str] = set()


def announce(clip: Clip) -> None:
    """Print the clip's messages and warnings to stderr, each once per process."""
    for line in (*clip.messages, *(f"warning: {w}" for w in clip.warnings)):
        if line not in _ANNOUNCED:
            _ANNOUNCED.add(line)
            print(f"srb-track: {line}", file=sys.stderr)
