"""Rendering a retargeted motion: the shaded MuJoCo renderer, or a matplotlib stick figure.

``make_renderer`` returns the shaded renderer (``mmik.shaded``) where the ``mujoco``
package and a headless GL (EGL or OSMesa) are available, else the stick figure below,
with a message saying why. Both draw frame t as an (H, W, 3) image and make filmstrips.

Stick figure: each frame draws the body's segments (parent joint to child joint, and each joint to
the frames on its link: toes, heels, wrists; a leaf link without frames to twice its
COM offset), the SRB as the box of equal mass and inertia at the SRB's pose, the SRB's
contact points (filled when the foot is in stance) and a ground grid around the COM.
The camera follows the COM. Videos are written with imageio (MP4 through
imageio-ffmpeg, GIF through Pillow).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import matplotlib

matplotlib.use("Agg")
import imageio.v2 as imageio
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin
from tqdm import tqdm

from mmik.ground import ground_height_fn
from mmik.retarget import RetargetResult
from srb_env.character import Character
from srb_env.character.shapes import box_edges_of_inertia
from srb_env.motion import Motion
from srb_env.reference import ReferenceSRB

#: Half-width of the view cube around the COM, m.
VIEW_HALF_M = 0.9
#: Box corner pairs forming its 12 edges (corners indexed by bits x, y, z).
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def box_half_extents(mass_kg: float, inertia_kgm2: np.ndarray) -> np.ndarray:
    """(3,) half sizes (m) of the uniform box of ``mass_kg`` with diagonal ``inertia_kgm2``.

    For a box of sizes (a, b, c): I_x = m (b^2 + c^2) / 12 and so on.
    """
    return 0.5 * np.maximum(box_edges_of_inertia(mass_kg, inertia_kgm2), 1e-3)


def skeleton_segments(model: pin.Model) -> list[tuple[str, int, str, int, np.ndarray]]:
    """Segments as (kind, index, kind, index, offset): from a joint ("j", id) to a child
    joint or a frame on its link ("f", id), or to a fixed offset on a leaf link ("o")."""
    segments: list[tuple[str, int, str, int, np.ndarray]] = []
    has_end = set()
    for j in range(2, model.njoints):
        segments.append(("j", int(model.parents[j]), "j", j, np.zeros(3)))
        has_end.add(int(model.parents[j]))
    for f, frame in enumerate(model.frames):
        if frame.type == pin.FrameType.OP_FRAME or (
            frame.type == pin.FrameType.BODY and np.linalg.norm(frame.placement.translation) > 1e-6
        ):
            segments.append(("j", int(frame.parentJoint), "f", f, np.zeros(3)))
            has_end.add(int(frame.parentJoint))
    for j in range(1, model.njoints):
        lever = model.inertias[j].lever
        if j not in has_end and np.linalg.norm(lever) > 1e-6:
            segments.append(("j", j, "o", j, 2 * lever))
    return segments


class StickFigureRenderer:
    """Draws frames of one retargeted motion (state: the figure and its artists).

    Args:
        character: the full-body character.
        result: the retargeted motion (poses, and the SRB rollout it came from).
        srb_half_extents_m: (3,) SRB box half sizes (``box_half_extents``).
        ground: z = h(xy) for (..., 2) points, or None for z = 0.
        size_px: image width and height.
    """

    def __init__(
        self,
        character: Character,
        result: RetargetResult,
        srb_half_extents_m: np.ndarray,
        ground: Callable[[np.ndarray], np.ndarray] | None = None,
        size_px: int = 480,
    ) -> None:
        self.model = character.model
        self.data = self.model.createData()
        self.result = result
        self.ground = ground or (lambda xy: np.zeros(np.shape(xy)[:-1]))
        self.segments = skeleton_segments(self.model)
        corners = np.array([[(c >> i) & 1 for i in range(3)] for c in range(8)]) * 2 - 1
        self.box_corners = corners * srb_half_extents_m
        self.fig = plt.figure(figsize=(size_px / 100, size_px / 100), dpi=100)
        self.fig.subplots_adjust(0, 0, 1, 1)
        ax = self.fig.add_subplot(projection="3d")
        ax.view_init(elev=12, azim=-60)
        ax.set_box_aspect((1, 1, 1), zoom=1.3)
        ax.set_axis_off()
        self.ax = ax
        # Artists are made once and moved each frame (set_data_3d), which is much faster
        # than clearing and redrawing the axes.
        self.grid_lines = [ax.plot([], [], [], color="0.8", lw=0.6)[0] for _ in range(18)]
        self.body_lines = [ax.plot([], [], [], color="tab:blue", lw=2)[0] for _ in self.segments]
        self.box_lines = [ax.plot([], [], [], color="tab:orange", lw=1)[0] for _ in _BOX_EDGES]
        self.stance_dots = ax.plot([], [], [], "o", color="tab:red", ms=4)[0]
        self.swing_dots = ax.plot([], [], [], "o", mfc="none", mec="tab:red", ms=4)[0]
        self.title = ax.set_title("", fontsize=9, y=0.92)

    def _point(self, kind: str, index: int, offset: np.ndarray) -> np.ndarray:
        if kind == "f":
            return self.data.oMf[index].translation
        return self.data.oMi[index].act(offset)

    def draw(self, t: int) -> np.ndarray:
        """Render frame ``t``; returns an (H, W, 3) uint8 image."""
        ax, roll = self.ax, self.result.rollout
        pin.framesForwardKinematics(self.model, self.data, self.result.q[t])
        com = roll.com_pos_m[t]
        grid = np.linspace(-VIEW_HALF_M, VIEW_HALF_M, 9)
        lines = [np.stack([com[0] + grid, np.full(9, com[1] + g)], axis=1) for g in grid]
        lines += [np.stack([np.full(9, com[0] + g), com[1] + grid], axis=1) for g in grid]
        for artist, line in zip(self.grid_lines, lines, strict=True):
            artist.set_data_3d(line[:, 0], line[:, 1], self.ground(line))
        for artist, (kind_a, a, kind_b, b, offset) in zip(
            self.body_lines, self.segments, strict=True
        ):
            ends = np.stack([self._point(kind_a, a, np.zeros(3)), self._point(kind_b, b, offset)])
            artist.set_data_3d(*ends.T)
        box = com + self.box_corners @ roll.rot[t].T
        for artist, (a, b) in zip(self.box_lines, _BOX_EDGES, strict=True):
            artist.set_data_3d(*box[[a, b]].T)
        points = roll.contact_points_m[t]
        stance = np.repeat(roll.contact[t], points.shape[1])
        flat = points.reshape(-1, 3)
        self.stance_dots.set_data_3d(*flat[stance].T)
        self.swing_dots.set_data_3d(*flat[~stance].T)
        ax.set_xlim(com[0] - VIEW_HALF_M, com[0] + VIEW_HALF_M)
        ax.set_ylim(com[1] - VIEW_HALF_M, com[1] + VIEW_HALF_M)
        ax.set_zlim(0.0, 2 * VIEW_HALF_M)
        self.title.set_text(f"t = {roll.time_s[t]:.2f} s")
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    @property
    def num_frames(self) -> int:
        return len(self.result.q)

    def filmstrip(self, frames: list[int]) -> np.ndarray:
        """Frames side by side: an (H, W * len(frames), 3) image (for stills in the docs)."""
        return np.concatenate([self.draw(t) for t in frames], axis=1)

    def close(self) -> None:
        plt.close(self.fig)


class Renderer(Protocol):
    """What videos and stills need of a renderer."""

    @property
    def num_frames(self) -> int: ...

    def draw(self, t: int) -> np.ndarray: ...

    def filmstrip(self, frames: list[int]) -> np.ndarray: ...


def make_renderer(
    motion: Motion, ref: ReferenceSRB, result: RetargetResult, reference: bool = False
) -> Renderer:
    """The shaded renderer for ``result``, or the stick figure where MuJoCo cannot render.

    Args:
        motion: the clip (its character); ``ref`` its reference SRB (the SRB box).
        result: the retargeted motion.
        reference: shaded only: draw the reference pose beside the body.
    """
    half = box_half_extents(ref.mass_kg, ref.mean_inertia_body_kgm2)
    terrain = result.rollout.terrain_config
    flat = terrain is None or (terrain.get("kind") == "flat" and not terrain.get("height_offset_m"))
    ground = ground_height_fn(terrain)
    try:
        from mmik.shaded import ShadedRenderer

        return ShadedRenderer(motion.character, result, half, None if flat else ground, reference)
    except (ImportError, RuntimeError) as err:
        print(f"mmik: shaded rendering unavailable ({err}); drawing a stick figure instead")
        return StickFigureRenderer(motion.character, result, half, ground)


def write_video(path: Path, renderer: Renderer, fps: float, progress: bool) -> None:
    """Every frame of the renderer's motion to ``path`` (.mp4 or .gif by its suffix)."""
    frames = range(renderer.num_frames)
    if progress:
        frames = tqdm(frames, desc="video", unit="frame")
    if path.suffix.lower() == ".gif":
        writer = imageio.get_writer(path, mode="I", duration=1.0 / fps, loop=0)
    else:
        writer = imageio.get_writer(path, fps=fps, macro_block_size=1)
    with writer:
        for t in frames:
            writer.append_data(renderer.draw(t))
