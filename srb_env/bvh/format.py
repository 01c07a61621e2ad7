"""BVH file syntax: parse text into a ``BvhFile`` and format one back into text.

A BVH file is a ``HIERARCHY`` section (one ``ROOT`` with nested ``JOINT`` and
``End Site`` blocks, each with an ``OFFSET`` and, for joints, ``CHANNELS``)
followed by a ``MOTION`` section (``Frames:``, ``Frame Time:``, then one line
of channel values per frame). This module knows the syntax and the channel
names only; units and axes are :mod:`srb_env.bvh.geometry`'s, the character model
:mod:`srb_env.character.bvh_skeleton`'s and the clip :mod:`srb_env.motion.bvh`'s.

The parser is hand-written rather than taken from PyPI: ``bvhio`` 1.5.4 (the
maintained candidate) stores values in PyGLM float32 vectors (too coarse for a
1e-6 round trip), silently skips unknown channel names, does not check the
column count or NaN values of a frame and fails with an ``IndexError`` on a
truncated file, so it cannot give errors that name the file and the line.
Lines may end in LF, CRLF or CR, mixed; tokens are separated by any whitespace.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from srb_env.errors import MotionFormatError

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_BY_LOWER = {name.lower(): name for name in POSITION_CHANNELS + ROTATION_CHANNELS}
_FRAMES_RE = re.compile(r"^Frames:\s*(\S+)$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^Frame\s+Time:\s*(\S+)$", re.IGNORECASE)


class BvhFormatError(MotionFormatError):
    """A BVH file that cannot be read; the message starts with ``<file>:<line>:``."""


@dataclass(frozen=True, eq=False)
class BvhJoint:
    """One ``ROOT`` or ``JOINT`` block of a BVH hierarchy.

    Attributes:
        name: joint name as written (may contain a namespace such as ``mixamorig:``).
        parent: index of the parent joint in ``BvhFile.joints``; None for the root.
        offset: (3,) rest position of the joint in its parent's frame, file units.
        channels: channel names in file order, each one of ``POSITION_CHANNELS`` or
            ``ROTATION_CHANNELS`` (spelled as there whatever the file's case).
        end_site: (3,) offset of the ``End Site`` block in this joint's frame, file
            units; None when the joint has none.
        line: 1-based line of the ``ROOT``/``JOINT`` keyword (for error messages).
    """

    name: str
    parent: int | None
    offset: np.ndarray
    channels: tuple[str, ...]
    end_site: np.ndarray | None
    line: int

    @property
    def rotation_axes(self) -> str:
        """Rotation channel axes in file order, e.g. ``"ZYX"``; "" when none."""
        return "".join(c[0] for c in self.channels if c in ROTATION_CHANNELS)


@dataclass(frozen=True, eq=False)
class BvhFile:
    """A parsed BVH file.

    Attributes:
        source: file name (or a description) used in error messages.
        joints: joints in file (depth-first) order, parents before children.
        frame_time_s: seconds between frames.
        data: (T, C) channel values, one row per frame, in the joints' channel
            order; positions in file units, rotations in degrees.
        frame_lines: (T,) 1-based line number of each frame (for error messages).
    """

    source: str
    joints: tuple[BvhJoint, ...]
    frame_time_s: float
    data: np.ndarray
    frame_lines: np.ndarray

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return len(self.data)

    def channel_columns(self, index: int) -> slice:
        """Columns of ``data`` that hold the channels of joint ``index``."""
        start = sum(len(j.channels) for j in self.joints[:index])
        return slice(start, start + len(self.joints[index].channels))

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name``.

        Raises:
            KeyError: naming the file and listing the joints when there is none.
        """
        for index, joint in enumerate(self.joints):
            if joint.name == name:
                return index
        names = [j.name for j in self.joints]
        raise KeyError(f"{self.source}: no joint named {name!r}; joints: {names}")


def euler_to_matrix(angles_deg: np.ndarray, axes: str) -> np.ndarray:
    """Rotation matrices of BVH rotation channels.

    BVH rotations are intrinsic, applied in the listed channel order: channels
    ``Zrotation Yrotation Xrotation`` with values (a, b, c) give
    ``Rz(a) @ Ry(b) @ Rx(c)``, which maps child-frame vectors to the parent frame.

    Args:
        angles_deg: (T, len(axes)) angles in degrees.
        axes: rotation axes in channel order, e.g. ``"ZYX"``, ``"X"``; "" gives identity.

    Returns:
        (T, 3, 3) rotation matrices.
    """
    # Imported here: scipy.spatial costs a third of the env's warm start, and only BVH
    # clips need it (benchmarks/startup_time.py).
    from scipy.spatial.transform import Rotation

    angles_deg = np.asarray(angles_deg, dtype=float)
    if not axes:
        return np.broadcast_to(np.eye(3), (len(angles_deg), 3, 3)).copy()
    return Rotation.from_euler(axes.upper(), angles_deg, degrees=True).as_matrix()


def matrix_to_euler(rot: np.ndarray, axes: str) -> np.ndarray:
    """Inverse of ``euler_to_matrix`` for three distinct axes (e.g. ``"ZYX"``, ``"ZXY"``).

    Args:
        rot: (T, 3, 3) rotation matrices.
        axes: three distinct axes in channel order.

    Returns:
        (T, 3) angles in degrees; the middle one in [-90, 90].
    """
    from scipy.spatial.transform import Rotation  # see euler_to_matrix

    if len(axes) != 3 or len(set(axes.upper())) != 3:
        raise ValueError(f"rotation order {axes!r} must name X, Y and Z once each")
    with warnings.catch_warnings():
        # At gimbal lock scipy sets the third angle to zero and warns; the angles
        # still give the same rotation, which is all a BVH file needs.
        warnings.filterwarnings("ignore", "Gimbal lock detected", UserWarning)
        return Rotation.from_matrix(rot).as_euler(axes.upper(), degrees=True)


class _Tokens:
    """Whitespace-separated tokens of the HIERARCHY section, each with its line number."""

    def __init__(self, lines: list[str], source: str) -> None:
        self.source = source
        self.items: list[tuple[str, int]] = []
        self.motion_line = 0  # 0-based index of the MOTION line, 0 if missing
        for number, line in enumerate(lines, start=1):
            words = line.split()
            if words and words[0].upper() == "MOTION":
                self.motion_line = number - 1
                break
            self.items.extend((word, number) for word in words)
        self.pos = 0
        self.last_line = self.items[-1][1] if self.items else 1

    def error(self, message: str, line: int | None = None) -> BvhFormatError:
        return BvhFormatError(f"{self.source}:{line or self.line}: {message}")

    @property
    def line(self) -> int:
        return self.items[self.pos][1] if self.pos < len(self.items) else self.last_line

    def next(self, expected: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            where = "MOTION" if self.motion_line else "the end of the file"
            raise self.error(f"hierarchy ends (at {where}) where {expected} was expected")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, keyword: str) -> int:
        word, line = self.next(f"{keyword!r}")
        if word.upper() != keyword.upper():
            raise self.error(f"expected {keyword!r}, found {word!r}", line)
        return line

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def rest_of_line(self, line: int) -> list[str]:
        words = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line:
            words.append(self.items[self.pos][0])
            self.pos += 1
        return words

    def number(self, what: str) -> float:
        word, line = self.next(what)
        try:
            value = float(word)
        except ValueError:
            raise self.error(f"{what}: {word!r} is not a number", line) from None
        if not np.isfinite(value):
            raise self.error(f"{what}: {word!r} is not finite", line)
        return value

    def vector(self, what: str) -> np.ndarray:
        return np.array([self.number(f"{what} component {k}") for k in "xyz"])


def _joint_name(tokens: _Tokens, joints: list[BvhJoint], line: int) -> str:
    """The name after ROOT/JOINT at ``line``, with the block's ``{`` consumed."""
    words = tokens.rest_of_line(line)
    opened = bool(words) and words[-1] == "{"
    name = " ".join(words[:-1] if opened else words)
    if not name or "{" in name or "}" in name:
        raise tokens.error("a joint needs a name after ROOT/JOINT", line)
    if any(j.name == name for j in joints):
        raise tokens.error(f"joint name {name!r} is used twice", line)
    if not opened:
        tokens.expect("{")
    return name


def _channels(tokens: _Tokens, name: str) -> tuple[str, ...]:
    """The joint's ``CHANNELS n c1 .. cn`` line, if it has one; () otherwise."""
    if (tokens.peek() or "").upper() != "CHANNELS":
        return ()
    channels_line = tokens.expect("CHANNELS")
    count = tokens.number(f"joint {name!r} channel count")
    if count != int(count) or not 0 <= count <= 6:
        raise tokens.error(f"joint {name!r}: channel count {count:g} not in 0..6", channels_line)
    parsed: list[str] = []
    for _ in range(int(count)):
        word, word_line = tokens.next(f"a channel name of joint {name!r}")
        channel = _CHANNEL_BY_LOWER.get(word.lower())
        if channel is None:
            raise tokens.error(
                f"joint {name!r}: unknown channel {word!r}; expected one of "
                f"{POSITION_CHANNELS + ROTATION_CHANNELS}",
                word_line,
            )
        if channel in parsed:
            raise tokens.error(f"joint {name!r}: channel {channel} listed twice", word_line)
        parsed.append(channel)
    return tuple(parsed)


def _end_site(tokens: _Tokens, name: str, line: int, second: bool) -> np.ndarray:
    """The offset of an ``End Site`` block whose ``End`` keyword at ``line`` was consumed;
    ``second``: the joint has had one (an error)."""
    if [w.upper() for w in tokens.rest_of_line(line)][:1] != ["SITE"]:
        raise tokens.error("expected 'End Site'", line)
    if second:
        raise tokens.error(f"joint {name!r} has a second End Site", line)
    tokens.expect("{")
    tokens.expect("OFFSET")
    offset = tokens.vector(f"End Site of joint {name!r} OFFSET")
    tokens.expect("}")
    return offset


def _parse_joint(tokens: _Tokens, joints: list[BvhJoint], parent: int | None, line: int) -> None:
    """Parse one joint block; the ROOT/JOINT keyword at ``line`` has been consumed."""
    name = _joint_name(tokens, joints, line)
    tokens.expect("OFFSET")
    offset = tokens.vector(f"joint {name!r} OFFSET")
    channels = _channels(tokens, name)
    index = len(joints)
    joints.append(BvhJoint(name, parent, offset, channels, None, line))
    end_site = None
    while True:
        word, word_line = tokens.next(f"'}}' closing joint {name!r} (opened at line {line})")
        keyword = word.upper()
        if keyword == "}":
            break
        if keyword == "JOINT":
            _parse_joint(tokens, joints, index, word_line)
        elif keyword == "END":
            end_site = _end_site(tokens, name, word_line, second=end_site is not None)
        else:
            raise tokens.error(
                f"in joint {name!r}: expected JOINT, End Site or '}}', found {word!r}"
            )
    if end_site is not None:
        old = joints[index]
        joints[index] = BvhJoint(old.name, parent, old.offset, old.channels, end_site, old.line)


def _parse_hierarchy(tokens: _Tokens) -> list[BvhJoint]:
    """The joints of the HIERARCHY section, checked to declare channels and reach MOTION."""
    tokens.expect("HIERARCHY")
    joints: list[BvhJoint] = []
    _parse_joint(tokens, joints, None, tokens.expect("ROOT"))
    if tokens.peek() is not None:
        word = tokens.peek()
        raise tokens.error(f"expected MOTION after the ROOT block, found {word!r}")
    if not tokens.motion_line:
        raise tokens.error("no MOTION section after the hierarchy", tokens.last_line)
    if sum(len(j.channels) for j in joints) == 0:
        raise tokens.error("the hierarchy declares no channels", joints[0].line)
    return joints


def _frame_time_s(tokens: _Tokens, body: list[tuple[int, str]], n_lines: int) -> float:
    """The seconds of ``Frame Time: dt``: pops ``Frames: N`` and ``Frame Time: dt`` from
    the front of ``body`` (the MOTION section's non-empty (line number, text) pairs) and
    checks that N frame lines remain."""
    header = []
    for pattern, what in ((_FRAMES_RE, "Frames: <count>"), (_FRAME_TIME_RE, "Frame Time: <s>")):
        if not body:
            raise tokens.error(f"file ends where '{what}' was expected", n_lines)
        number, line = body.pop(0)
        match = pattern.match(line)
        if match is None:
            raise tokens.error(f"expected '{what}', found {line[:40]!r}", number)
        header.append((match.group(1), number))
    (count_text, count_line), (time_text, time_line) = header
    try:
        declared = int(count_text)
    except ValueError:
        raise tokens.error(f"frame count {count_text!r} is not an integer", count_line) from None
    try:
        frame_time = float(time_text)
    except ValueError:
        raise tokens.error(f"frame time {time_text!r} is not a number", time_line) from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise tokens.error(f"frame time {time_text} s must be > 0", time_line)
    if declared <= 0:
        raise tokens.error(f"'Frames: {count_text}': the file has no frames", count_line)
    if len(body) < declared:
        last = body[-1][0] if body else time_line
        raise tokens.error(
            f"truncated: 'Frames: {declared}' (line {count_line}) but only {len(body)} frame "
            "lines follow",
            last,
        )
    if len(body) > declared:
        raise tokens.error(
            f"'Frames: {declared}' (line {count_line}) but {len(body)} frame lines follow; "
            "this is the first extra one",
            body[declared][0],
        )
    return frame_time


def _frame_values(
    tokens: _Tokens, body: list[tuple[int, str]], joints: list[BvhJoint]
) -> np.ndarray:
    """(T, C) values of the frame lines ``body``, checked for count and finiteness."""
    width = sum(len(j.channels) for j in joints)
    data = np.empty((len(body), width))
    for row, (number, line) in enumerate(body):
        words = line.split()
        if len(words) != width:
            raise tokens.error(
                f"frame {row} has {len(words)} values; the hierarchy declares {width} channels",
                number,
            )
        try:
            data[row] = [float(w) for w in words]
        except ValueError:
            bad = next(w for w in words if not _is_float(w))
            raise tokens.error(f"frame {row}: {bad!r} is not a number", number) from None
    finite = np.isfinite(data)
    if not finite.all():
        row, column = np.argwhere(~finite)[0]
        joint, channel = _channel_name(joints, int(column))
        raise tokens.error(
            f"frame {row}: value {data[row, column]} of {joint}.{channel} (column {column}) "
            "is not finite",
            int(body[row][0]),
        )
    return data


def parse_bvh(text: str, source: str = "<string>") -> BvhFile:
    """Parse the text of a BVH file.

    Args:
        text: the whole file.
        source: name used in error messages.

    Raises:
        BvhFormatError: ``<source>:<line>: <what is wrong>`` for a missing keyword or
            brace, a truncated hierarchy, an unknown or repeated channel name, a frame
            with the wrong number of values or a non-numeric, NaN or infinite one, zero
            frames, or a ``Frames:`` count that does not match the frame lines.
    """
    lines = text.splitlines()  # LF, CRLF and CR, mixed
    tokens = _Tokens(lines, source)
    joints = _parse_hierarchy(tokens)
    # MOTION: "Frames: N", "Frame Time: dt", then one line per frame.
    body = [(n, line.strip()) for n, line in enumerate(lines, start=1)][tokens.motion_line + 1 :]
    body = [(n, line) for n, line in body if line]
    frame_time = _frame_time_s(tokens, body, len(lines))
    data = _frame_values(tokens, body, joints)
    frame_lines = np.array([number for number, _ in body])
    return BvhFile(source, tuple(joints), frame_time, data, frame_lines)


def _is_float(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _channel_name(joints: list[BvhJoint], column: int) -> tuple[str, str]:
    for joint in joints:
        if column < len(joint.channels):
            return joint.name, joint.channels[column]
        column -= len(joint.channels)
    raise IndexError(column)


def read_bvh(path: str | Path) -> BvhFile:
    """Read and parse a BVH file (UTF-8, or Latin-1 when it is not valid UTF-8).

    Raises:
        FileNotFoundError: when ``path`` does not exist.
        BvhFormatError: see ``parse_bvh``.
    """
    path = Path(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    return parse_bvh(text, str(path))


def _fmt(value: float) -> str:
    # 9 decimals: 5e-10 deg or file units of rounding, far below any tolerance we use.
    text = f"{value:.9f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def format_bvh(bvh: BvhFile) -> str:
    """The text of ``bvh`` in the standard layout (tab indents, LF line ends).

    Every joint without children gets an ``End Site`` (at its own origin when it
    has none), as Blender and most tools expect.
    """
    children: dict[int | None, list[int]] = {}
    for index, joint in enumerate(bvh.joints):
        children.setdefault(joint.parent, []).append(index)
    out = ["HIERARCHY"]
    order: list[int] = []

    def emit(index: int, depth: int) -> None:
        order.append(index)
        joint, pad = bvh.joints[index], "\t" * depth
        out.append(f"{pad}{'ROOT' if joint.parent is None else 'JOINT'} {joint.name}")
        out.append(pad + "{")
        out.append(f"{pad}\tOFFSET {' '.join(_fmt(v) for v in joint.offset)}")
        out.append(f"{pad}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}".rstrip())
        for child in children.get(index, []):
            emit(child, depth + 1)
        if joint.end_site is not None or not children.get(index):
            end = np.zeros(3) if joint.end_site is None else joint.end_site
            out.extend(
                [
                    f"{pad}\tEnd Site",
                    f"{pad}\t{{",
                    f"{pad}\t\tOFFSET {' '.join(_fmt(v) for v in end)}",
                    f"{pad}\t}}",
                ]
            )
        out.append(pad + "}")

    roots = children.get(None, [])
    if roots != [0]:
        raise ValueError(f"{bvh.source}: a BVH hierarchy needs joint 0 as its only root")
    emit(0, 0)
    if order != list(range(len(bvh.joints))):
        raise ValueError(f"{bvh.source}: joints must be in depth-first order to match the data")
    out += ["MOTION", f"Frames: {bvh.num_frames}", f"Frame Time: {_fmt(bvh.frame_time_s)}"]
    out.extend(" ".join(_fmt(v) for v in row) for row in bvh.data)
    return "\n".join(out) + "\n"
