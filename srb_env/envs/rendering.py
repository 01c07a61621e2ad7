"""Pictures of an SRBTrack episode: one RGB frame per step (matplotlib, off screen), videos.

A frame shows, in a 3-D view that follows the COM:

* the terrain around the body (a shaded surface patch);
* the SRB as its *equivalent box*, the solid box of the body's mass with the same
  principal inertia (edges ``a_i = sqrt(6 / m (tr I - 2 I_ii))``), translucent blue;
* the reference SRB as the same box, a translucent grey ghost;
* each foot as a segment from toe to heel on the ground (green in stance, orange in
  swing);
* contact forces as red arrows from their points, 1 m per body weight (m g);
* a running push as a magenta arrow ending at its point of application, 1 m per m g.

``SrbRenderer`` owns one figure and redraws it per frame (tens of ms a frame);
``write_video`` saves frames as MP4 (ffmpeg via imageio) or GIF.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from srb_env.character.shapes import box_edges_of_inertia
from srb_env.sim.rigid_body import STANDARD_GRAVITY
from srb_env.terrain import Terrain

#: Half side of the square terrain patch drawn around the COM (m).
PATCH_HALF_M = 1.5
#: Terrain samples per side of the patch.
PATCH_SAMPLES = 16
#: Vertical extent of the view above / below the terrain under the COM (m).
VIEW_ABOVE_M = 1.8
VIEW_BELOW_M = 0.3

#: Corner signs of a box, and its six faces as corner indices.
_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_FACES = ((0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5))


def box_faces(position_m: np.ndarray, rotation: np.ndarray, edges_m: np.ndarray) -> np.ndarray:
    """(6, 4, 3) world corners of the faces of a box centred at ``position_m``."""
    corners = position_m + (_CORNERS * (0.5 * edges_m)) @ rotation.T
    return corners[np.array(_FACES)]


@dataclass(frozen=True)
class FrameData:
    """What one frame shows (world frame, SI units).

    Attributes:
        com_pos_m, rotation: the SRB's COM (3,) and orientation (3, 3).
        ref_com_pos_m, ref_rotation: the reference SRB's.
        foot_points_m: (F, K, 3) contact points per foot [toe ... heel], on the terrain.
        foot_stance: (F,) bool.
        forces_n: (F * K, 3) contact forces per point.
        push_force_n: (3,) running push (zero for none).
        push_point_m: (3,) its point of application.
        time_s: episode time, shown in the title.
        phase_rad: phase psi, shown in the title.
        box_corners_m: (B, 8, 3) the boxes' corners (bottom four first), B >= 0.
        box_force_n: (B, 3) the character's force on each box.
        hand_point_m: (B, 3) where the hands touch each box.
    """

    com_pos_m: np.ndarray
    rotation: np.ndarray
    ref_com_pos_m: np.ndarray
    ref_rotation: np.ndarray
    foot_points_m: np.ndarray
    foot_stance: np.ndarray
    forces_n: np.ndarray
    push_force_n: np.ndarray
    push_point_m: np.ndarray
    time_s: float
    phase_rad: float
    box_corners_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 8, 3)))
    box_force_n: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    hand_point_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


#: The six faces of a box by its corners as ``box_corners_m`` orders them.
_BOX_CORNER_FACES = (
    (0, 1, 2, 3),
    (4, 5, 6, 7),
    (0, 1, 5, 4),
    (1, 2, 6, 5),
    (2, 3, 7, 6),
    (3, 0, 4, 7),
)


class SrbRenderer:
    """Off-screen renderer of SRB frames.

    Args:
        terrain: the ground (``height_m`` is sampled around the COM).
        mass_kg: body mass (sizes the box and scales the force arrows).
        inertia_body_kgm2: (3, 3) body inertia (sizes the box).
        gravity_mps2: gravity magnitude (the force scale is 1 m per m g; standard gravity if 0).
        size_px: (width, height) of the frames.
    """

    def __init__(
        self,
        terrain: Terrain,
        mass_kg: float,
        inertia_body_kgm2: np.ndarray,
        gravity_mps2: float,
        size_px: tuple[int, int] = (640, 480),
    ):
        # Imported here: matplotlib is only needed when rendering.
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.terrain = terrain
        self.edges_m = box_edges_of_inertia(mass_kg, inertia_body_kgm2)
        self.force_scale_m_per_n = 1.0 / (mass_kg * (gravity_mps2 or STANDARD_GRAVITY))
        dpi = 100
        self._figure = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi)
        self._canvas = FigureCanvasAgg(self._figure)
        self._figure.subplots_adjust(left=0.0, right=1.0, bottom=0.02, top=0.95)
        # Drawn in the order added (terrain, ghost, body, feet, arrows), so that arrows
        # stay visible inside the translucent body.
        self._axes = self._figure.add_subplot(projection="3d", computed_zorder=False)

    def render(self, frame: FrameData) -> np.ndarray:
        """(height, width, 3) uint8 RGB image of ``frame``."""
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        ax = self._axes
        ax.cla()
        cx, cy = frame.com_pos_m[:2]
        ground = float(self.terrain.height_m(np.array([cx, cy])))

        u = np.linspace(-PATCH_HALF_M, PATCH_HALF_M, PATCH_SAMPLES)
        gx, gy = np.meshgrid(cx + u, cy + u)
        gz = self.terrain.height_m(np.stack([gx, gy], axis=-1))
        ax.plot_surface(gx, gy, gz, color="0.8", alpha=0.6, linewidth=0, shade=True)

        ghost = box_faces(frame.ref_com_pos_m, frame.ref_rotation, self.edges_m)
        ax.add_collection3d(Poly3DCollection(ghost, facecolor="0.5", alpha=0.15, edgecolor="0.4"))
        body = box_faces(frame.com_pos_m, frame.rotation, self.edges_m)
        ax.add_collection3d(
            Poly3DCollection(body, facecolor="tab:blue", alpha=0.45, edgecolor="navy")
        )

        for points, stance in zip(frame.foot_points_m, frame.foot_stance, strict=True):
            color = "tab:green" if stance else "tab:orange"
            ax.plot(points[:, 0], points[:, 1], points[:, 2], color=color, linewidth=4)

        points = frame.foot_points_m.reshape(-1, 3)
        arrows = frame.forces_n * self.force_scale_m_per_n
        loaded = np.linalg.norm(frame.forces_n, axis=1) > 1e-6
        if loaded.any():
            p, a = points[loaded], arrows[loaded]
            ax.quiver(
                p[:, 0], p[:, 1], p[:, 2], a[:, 0], a[:, 1], a[:, 2], color="red", linewidth=2
            )
        for corners, force, hand in zip(
            frame.box_corners_m, frame.box_force_n, frame.hand_point_m, strict=True
        ):
            faces = corners[np.array(_BOX_CORNER_FACES)]
            ax.add_collection3d(
                Poly3DCollection(faces, facecolor="peru", alpha=0.7, edgecolor="saddlebrown")
            )
            if np.any(force):
                a = force * self.force_scale_m_per_n
                ax.quiver(*hand, *a, color="magenta", linewidth=2)
        if np.any(frame.push_force_n):
            a = frame.push_force_n * self.force_scale_m_per_n
            tail = frame.push_point_m - a
            ax.quiver(*tail, *a, color="magenta", linewidth=2)

        ax.set_xlim(cx - PATCH_HALF_M, cx + PATCH_HALF_M)
        ax.set_ylim(cy - PATCH_HALF_M, cy + PATCH_HALF_M)
        ax.set_zlim(ground - VIEW_BELOW_M, ground + VIEW_ABOVE_M)
        ax.set_box_aspect((2 * PATCH_HALF_M, 2 * PATCH_HALF_M, VIEW_BELOW_M + VIEW_ABOVE_M))
        ax.view_init(elev=15, azim=-60)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"t = {frame.time_s:5.2f} s   phase = {frame.phase_rad:4.2f} rad")
        self._canvas.draw()
        return np.asarray(self._canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Release the figure."""
        self._figure.clear()


def write_video(frames: list[np.ndarray], path: str | Path, fps: float) -> Path:
    """Write RGB frames to ``path``: ``.mp4`` (H.264 via ffmpeg) or ``.gif``.

    Raises:
        ValueError: no frames, or another extension.
    """
    import imageio.v2 as imageio

    path = Path(path)
    if not frames:
        raise ValueError("write_video: no frames")
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        # macro_block_size 1: keep the frame size (ffmpeg would otherwise pad to 16 px).
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
    elif suffix == ".gif":
        imageio.mimwrite(path, frames, duration=1000.0 / fps, loop=0)
    else:
        raise ValueError(f"write_video: {path} must end in .mp4 or .gif")
    return path
