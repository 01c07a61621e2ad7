"""Shaded rendering of a retargeted motion with MuJoCo's offscreen renderer (no physics).

A scene is built once as MJCF: each pinocchio joint's link is a MuJoCo body on a free
joint carrying that link's collision shapes (``mmik.body_shapes``: capsules, spheres,
boxes), the SRB a translucent box of its mass and mean inertia, and the ground a
checkered plane (flat terrain) or a height field sampled from the rollout's terrain
over the region the motion covers (height fields, slopes and stairs alike). Each frame
writes every link's world placement (pinocchio forward kinematics) into ``qpos`` and
runs ``mj_kinematics`` only. Pushes are drawn as red arrows from the point of
application along the force (``PUSH_ARROW_M_PER_N``), the SRB's contact points as small
spheres (red in stance, grey in swing), added to the scene after ``update_scene``. Left
limbs are drawn lighter than right ones. The camera follows the COM (low-pass filtered).
With ``reference=True`` the clip's pose x_bar is drawn as a pale ghost
``GHOST_OFFSET_M`` beside the body (to its right in the image), the camera between them.

Headless: MuJoCo's GL backend is chosen by ``MUJOCO_GL`` (``egl`` or ``osmesa``); this
module sets ``egl`` when the variable is unset. Shadows and multisampling are off: with
Mesa's software GL each costs 2-3x the frame time.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Callable

import mujoco
import numpy as np
import pinocchio as pin

from mmik.body_shapes import Shape, body_shapes
from mmik.retarget import RetargetResult
from srb_env.character import Character
from srb_env.character.bvh_skeleton import side_of
from srb_env.spatial import yaw_of

#: Arrow length per newton of push, m.
PUSH_ARROW_M_PER_N = 4e-3
#: The reference ghost's offset to the right of the body as the camera sees it, m.
GHOST_OFFSET_M = 1.0
#: Height-field resolution, m per cell, and margin around the motion's path, m.
HFIELD_CELL_M = 0.1
HFIELD_MARGIN_M = 4.0
#: Camera: distance (m), azimuth from the heading (deg), elevation (deg), follow rate.
CAMERA_DISTANCE_M = 3.0
CAMERA_LOOKAT_DZ_M = 0.05
CAMERA_AZIMUTH_DEG = 140.0
CAMERA_ELEVATION_DEG = -14.0
CAMERA_SMOOTHING = 0.15
#: Body colours by side: left limbs lighter than right ones, so the legs tell apart.
BODY_RGBA = {None: "0.30 0.45 0.80 1", "left": "0.45 0.70 0.95 1", "right": "0.15 0.25 0.60 1"}
GHOST_RGBA = {None: "0.85 0.85 0.85 0.5", "left": "0.95 0.95 0.95 0.5", "right": "0.7 0.7 0.7 0.5"}
SRB_RGBA = "1.0 0.55 0.1 0.12"


def _geom_xml(shape: Shape, rgba: str) -> str:
    pos = " ".join(f"{v:.6f}" for v in shape.placement.translation)
    quat = pin.Quaternion(shape.placement.rotation).coeffs()  # x, y, z, w
    wxyz = " ".join(f"{v:.6f}" for v in (quat[3], quat[0], quat[1], quat[2]))
    if shape.kind == "sphere":
        size = f"{shape.radius_m:.6f}"
    elif shape.kind == "capsule":
        size = f"{shape.radius_m:.6f} {shape.half_length_m:.6f}"
    else:
        size = " ".join(f"{v:.6f}" for v in shape.half_extents_m)
    return f'<geom type="{shape.kind}" size="{size}" pos="{pos}" quat="{wxyz}" rgba="{rgba}"/>'


def _figure_xml(model: pin.Model, shapes: tuple[Shape, ...], prefix: str, rgba: dict) -> str:
    """Bodies of one figure; ``rgba`` by side of the body ("left", "right", None)."""
    bodies = []
    for j in range(1, model.njoints):
        colour = rgba[side_of(model.names[j])]
        geoms = "".join(_geom_xml(s, colour) for s in shapes if s.joint_id == j)
        bodies.append(f'<body name="{prefix}{j}"><freejoint/>{geoms}</body>')
    return "".join(bodies)


def ground_xml(
    ground: Callable[[np.ndarray], np.ndarray] | None, xy_min: np.ndarray, xy_max: np.ndarray
) -> tuple[str, str, np.ndarray | None]:
    """(asset XML, worldbody XML, height-field data in [0, 1] or None) for the ground.

    ``ground`` None: a checkered plane at z = 0. Otherwise a height field over the
    box [xy_min, xy_max] (m) grown by ``HFIELD_MARGIN_M``, ``HFIELD_CELL_M`` per cell.
    """
    tex = (
        '<texture name="grid" type="2d" builtin="checker" rgb1="0.90 0.91 0.92" '
        'rgb2="0.74 0.76 0.78" width="256" height="256"/>'
        '<material name="ground" texture="grid" texrepeat="2 2" texuniform="true" '
        'reflectance="0"/>'
    )
    if ground is None:
        return tex, '<geom type="plane" size="0 0 1" material="ground"/>', None
    lo, hi = xy_min - HFIELD_MARGIN_M, xy_max + HFIELD_MARGIN_M
    ncol = int(np.ceil((hi[0] - lo[0]) / HFIELD_CELL_M)) + 1
    nrow = int(np.ceil((hi[1] - lo[1]) / HFIELD_CELL_M)) + 1
    xs = np.linspace(lo[0], hi[0], ncol)
    ys = np.linspace(lo[1], hi[1], nrow)
    heights = ground(np.stack(np.meshgrid(xs, ys), axis=-1))  # (nrow, ncol), row = y
    base, top = float(heights.min()), float(heights.max())
    elevation = max(top - base, 1e-3)
    centre = 0.5 * (lo + hi)
    half = 0.5 * (hi - lo)
    asset = tex + (
        f'<hfield name="terrain" nrow="{nrow}" ncol="{ncol}" '
        f'size="{half[0]:.4f} {half[1]:.4f} {elevation:.4f} 0.05"/>'
    )
    body = (
        f'<geom type="hfield" hfield="terrain" material="ground" '
        f'pos="{centre[0]:.4f} {centre[1]:.4f} {base:.4f}"/>'
    )
    return asset, body, ((heights - base) / elevation).ravel()


class ShadedRenderer:
    """Draws frames of one retargeted motion with ``mujoco.Renderer`` (state: the scene).

    Args:
        character: the full-body character.
        result: the retargeted motion (poses, the SRB rollout, the targets' x_bar).
        srb_half_extents_m: (3,) SRB box half sizes.
        ground: z = h(xy) of the terrain, or None for flat ground at z = 0.
        reference: also draw x_bar as a ghost beside the body.
        size_px: (width, height).

    Raises:
        RuntimeError: no GL context could be made (``MUJOCO_GL`` backend missing).
    """

    def __init__(
        self,
        character: Character,
        result: RetargetResult,
        srb_half_extents_m: np.ndarray,
        ground: Callable[[np.ndarray], np.ndarray] | None = None,
        reference: bool = False,
        size_px: tuple[int, int] = (640, 480),
    ) -> None:
        self.pin_model = character.model
        self.pin_data = self.pin_model.createData()
        self.result = result
        self.reference = reference
        shapes = body_shapes(character)
        com = result.rollout.com_pos_m
        asset, floor, hdata = ground_xml(ground, com[:, :2].min(axis=0), com[:, :2].max(axis=0))
        figures = _figure_xml(self.pin_model, shapes, "b", BODY_RGBA)
        if reference:
            figures += _figure_xml(self.pin_model, shapes, "g", GHOST_RGBA)
        half = " ".join(f"{v:.4f}" for v in srb_half_extents_m)
        width, height = size_px
        xml = f"""<mujoco>
  <visual><global offwidth="{width}" offheight="{height}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.4 0.4 0.4"/></visual>
  <asset><texture name="sky" type="skybox" builtin="gradient" rgb1="0.75 0.85 0.95"
    rgb2="0.97 0.98 1.0" width="64" height="64"/>{asset}</asset>
  <worldbody>
    <light directional="true" dir="-0.6 0.5 -0.5" diffuse="0.8 0.8 0.8" castshadow="false"/>
    {floor}{figures}
    <body name="srb"><freejoint/><geom type="box" size="{half}" rgba="{SRB_RGBA}"/></body>
  </worldbody>
</mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml)
        if hdata is not None:
            self.model.hfield_data[:] = hdata
        self.data = mujoco.MjData(self.model)
        try:
            self.renderer = mujoco.Renderer(self.model, height, width)
        except Exception as err:  # GL backends raise various types
            raise RuntimeError(
                f"no GL context for MuJoCo ({os.environ['MUJOCO_GL']}): {err}"
            ) from err
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance = CAMERA_DISTANCE_M
        self.camera.elevation = CAMERA_ELEVATION_DEG
        self._look, self._heading, self._last_t = None, 0.0, -2
        self._qadr = [int(self.model.jnt_qposadr[j]) for j in range(self.model.njnt)]

    @property
    def num_frames(self) -> int:
        return len(self.result.q)

    def _place_figure(self, q: np.ndarray, first_joint: int, shift: np.ndarray) -> None:
        pin.forwardKinematics(self.pin_model, self.pin_data, q)
        for j in range(1, self.pin_model.njoints):
            placement = self.pin_data.oMi[j]
            adr = self._qadr[first_joint + j - 1]
            self.data.qpos[adr : adr + 3] = placement.translation + shift
            quat = pin.Quaternion(placement.rotation).coeffs()
            self.data.qpos[adr + 3 : adr + 7] = quat[[3, 0, 1, 2]]

    def _follow(self, t: int) -> None:
        roll = self.result.rollout
        com, heading = roll.com_pos_m[t], float(yaw_of(roll.rot[t]))
        if self._look is None or t != self._last_t + 1:  # a jump (a still): no lag
            self._look, self._heading = com.copy(), heading
        else:  # low-pass the target and the heading, unwrapping the angle
            self._look += CAMERA_SMOOTHING * (com - self._look)
            turn = (heading - self._heading + np.pi) % (2 * np.pi) - np.pi
            self._heading += CAMERA_SMOOTHING * turn
        self._last_t = t
        self.camera.azimuth = np.degrees(self._heading) + CAMERA_AZIMUTH_DEG
        azimuth = np.radians(self.camera.azimuth)
        self._right = np.array([np.sin(azimuth), -np.cos(azimuth), 0.0])
        centre = self._look + (0.5 * GHOST_OFFSET_M * self._right if self.reference else 0.0)
        self.camera.lookat[:] = centre + np.array([0.0, 0.0, CAMERA_LOOKAT_DZ_M])

    def _add_marker(self, kind: int, size: np.ndarray, pos: np.ndarray, rgba: np.ndarray):
        scene = self.renderer.scene
        if scene.ngeom >= scene.maxgeom:
            return None
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(geom, kind, size, pos, np.eye(3).ravel(), rgba)
        scene.ngeom += 1
        return geom

    def draw(self, t: int) -> np.ndarray:
        """Render frame ``t``; returns an (H, W, 3) uint8 image."""
        roll, result = self.result.rollout, self.result
        self._place_figure(result.q[t], 0, np.zeros(3))
        self._follow(t)
        if self.reference:  # beside the body as the camera sees it
            shift = GHOST_OFFSET_M * self._right
            self._place_figure(result.targets.pose[t], self.pin_model.njoints - 1, shift)
        adr = self._qadr[-1]
        self.data.qpos[adr : adr + 3] = roll.com_pos_m[t]
        self.data.qpos[adr + 3 : adr + 7] = pin.Quaternion(roll.rot[t]).coeffs()[[3, 0, 1, 2]]
        mujoco.mj_kinematics(self.model, self.data)
        self.renderer.update_scene(self.data, self.camera)
        sphere = mujoco.mjtGeom.mjGEOM_SPHERE
        stance_rgba = np.array([0.85, 0.1, 0.1, 1.0])
        swing_rgba = np.array([0.5, 0.5, 0.5, 0.6])
        for f, points in enumerate(roll.contact_points_m[t]):
            rgba = stance_rgba if roll.contact[t, f] else swing_rgba
            for p in points:
                self._add_marker(sphere, np.full(3, 0.025), p, rgba)
        force = roll.push_force_n[t]
        if np.linalg.norm(force) > 0.0:
            start = roll.push_point_m[t] - PUSH_ARROW_M_PER_N * force
            geom = self._add_marker(
                mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), start, np.array([0.9, 0.1, 0.1, 1.0])
            )
            if geom is not None:
                mujoco.mjv_connector(
                    geom, mujoco.mjtGeom.mjGEOM_ARROW, 0.05, start, roll.push_point_m[t]
                )
        return self.renderer.render().copy()

    def filmstrip(self, frames: list[int]) -> np.ndarray:
        """Frames side by side: an (H, W * len(frames), 3) image (stills for the docs)."""
        return np.concatenate([self.draw(t) for t in frames], axis=1)

    def close(self) -> None:
        self.renderer.close()
