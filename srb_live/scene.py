"""The page's 3D scene (viser): terrain, SRB, contacts and forces, full body, ghost, camera.

World frame z up, metres. The terrain is drawn as a height mesh over a square patch
around the character, redrawn when the character nears its edge; the SRB is the box of
its mass and inertia (``mmik.render.box_half_extents``); the full body is the
character's collision shapes (``mmik.body_shapes``) placed by forward kinematics; the
reference ghost is the tracked SRB frame as a translucent box.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import viser

from mmik.body_shapes import Shape, body_shapes, shape_world
from mmik.render import box_half_extents
from srb_env.character import Character
from srb_env.sim.simulation import Snapshot
from srb_env.terrain import Terrain

#: Terrain patch half size (m) and grid step (m); redrawn when the COM is this far off centre.
PATCH_HALF_M = 6.0
PATCH_STEP_M = 0.1
REDRAW_OFFSET_M = 3.0
#: Force arrows: metres per newton.
FORCE_SCALE_M_PER_N = 1.0e-3
#: No shadows: software WebGL (a headless browser, a machine without a GPU) draws a
#: frame several times faster without the shadow pass.
FLAT = {"cast_shadow": False, "receive_shadow": False}
#: Rings of the capsule mesh per half sphere, and segments around.
CAPSULE_RINGS, CAPSULE_SEGMENTS = 4, 12

SRB_COLOUR = (70, 130, 220)
GHOST_COLOUR = (240, 180, 40)
BODY_COLOUR = (225, 130, 80)
TERRAIN_COLOUR = (120, 160, 110)
CONTACT_COLOUR = (40, 200, 80)
PUSH_COLOUR = (230, 40, 40)
BOX_COLOUR = (190, 130, 70)


def quaternion_wxyz(rot: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion (w, x, y, z) of a (3, 3) rotation."""
    x, y, z, w = pin.Quaternion(np.asarray(rot, dtype=float)).coeffs()
    return np.array([w, x, y, z])


def height_mesh(
    terrain: Terrain, centre_xy: np.ndarray, half_m: float = PATCH_HALF_M
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and faces (F, 3) of ``terrain`` over the square patch of half size
    ``half_m`` around ``centre_xy`` (grid step ``PATCH_STEP_M``; planes take two
    triangles, which a software-rendered tab draws much faster)."""
    planar = terrain.config()["kind"] in ("flat", "slope")
    n = 2 if planar else round(2 * half_m / PATCH_STEP_M) + 1
    xs = centre_xy[0] + np.linspace(-half_m, half_m, n)
    ys = centre_xy[1] + np.linspace(-half_m, half_m, n)
    grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    vertices = np.column_stack([grid, terrain.height_m(grid)])
    index = np.arange(n * n).reshape(n, n)
    a, b = index[:-1, :-1].ravel(), index[1:, :-1].ravel()
    c, d = index[1:, 1:].ravel(), index[:-1, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return vertices.astype(np.float32), faces.astype(np.uint32)


def capsule_mesh(radius_m: float, half_length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a capsule along local z: cylinder of half length
    ``half_length_m`` capped by half spheres of ``radius_m``."""
    lat = np.linspace(0.0, np.pi, 2 * CAPSULE_RINGS + 1)
    lon = np.linspace(0.0, 2 * np.pi, CAPSULE_SEGMENTS, endpoint=False)
    ring_z = radius_m * np.cos(lat) + np.where(lat <= np.pi / 2, half_length_m, -half_length_m)
    ring_r = radius_m * np.sin(lat)
    # The equator ring twice: once on each cap, so the cylinder joins them.
    ring_z = np.insert(ring_z, CAPSULE_RINGS + 1, ring_z[CAPSULE_RINGS] - 2 * half_length_m)
    ring_r = np.insert(ring_r, CAPSULE_RINGS + 1, ring_r[CAPSULE_RINGS])
    rings, segs = len(ring_z), len(lon)
    vertices = np.stack(
        [
            np.outer(ring_r, np.cos(lon)).ravel(),
            np.outer(ring_r, np.sin(lon)).ravel(),
            np.repeat(ring_z, segs),
        ],
        axis=1,
    )
    index = np.arange(rings * segs).reshape(rings, segs)
    nxt = np.roll(index, -1, axis=1)
    a, b, c, d = index[:-1], index[1:], nxt[1:], nxt[:-1]
    faces = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
    return vertices.astype(np.float32), faces.astype(np.uint32)


def _unit_geometry(shape: Shape) -> tuple[tuple, np.ndarray, np.ndarray, np.ndarray]:
    """(key, vertices, faces, scale (3,)) of a shape: shapes of one key share a mesh and
    differ by scale (spheres by radius, boxes by size; capsules only share exactly)."""
    if shape.kind == "sphere":
        vertices, faces = capsule_mesh(1.0, 0.0)
        return ("sphere",), vertices, faces, np.full(3, shape.radius_m)
    if shape.kind == "box":
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
        faces = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
        return ("box",), corners.astype(np.float32), faces.astype(np.uint32), shape.half_extents_m
    key = ("capsule", round(shape.radius_m, 6), round(shape.half_length_m, 6))
    vertices, faces = capsule_mesh(shape.radius_m, shape.half_length_m)
    return key, vertices, faces, np.ones(3)


class FullBodyNodes:
    """The full body's shapes in the scene, one batched mesh per shared geometry (a
    frame is then a few messages, not two per shape). State: pinocchio data, the nodes."""

    def __init__(self, server: viser.ViserServer, character: Character, prefix: str):
        self.model = character.model
        self.data = self.model.createData()
        self.shapes = body_shapes(character)
        groups: dict[tuple, list[int]] = {}
        geometry = {}
        scales = np.empty((len(self.shapes), 3))
        for i, shape in enumerate(self.shapes):
            key, vertices, faces, scales[i] = _unit_geometry(shape)
            groups.setdefault(key, []).append(i)
            geometry[key] = (vertices, faces)
        self.groups = [np.array(members) for members in groups.values()]
        self.nodes = []
        for n, (key, members) in enumerate(groups.items()):
            vertices, faces = geometry[key]
            count = len(members)
            self.nodes.append(
                server.scene.add_batched_meshes_simple(
                    f"{prefix}/group_{n}",
                    vertices,
                    faces,
                    batched_wxyzs=np.tile([1.0, 0.0, 0.0, 0.0], (count, 1)),
                    batched_positions=np.zeros((count, 3)),
                    batched_scales=scales[members],
                    batched_colors=BODY_COLOUR,
                    lod="off",
                    side="double",
                    **FLAT,
                )
            )

    def show(self, q: np.ndarray) -> None:
        """Place the shapes at pose ``q`` (nq,)."""
        pin.forwardKinematics(self.model, self.data, q)
        worlds = [shape_world(shape, self.data) for shape in self.shapes]
        positions = np.array([w.translation for w in worlds])
        wxyzs = np.array([quaternion_wxyz(w.rotation) for w in worlds])
        for members, node in zip(self.groups, self.nodes, strict=True):
            node.batched_positions = positions[members]
            node.batched_wxyzs = wxyzs[members]

    def set_visible(self, visible: bool) -> None:
        for node in self.nodes:
            if node.visible != visible:
                node.visible = visible

    def remove(self) -> None:
        for node in self.nodes:
            node.remove()


class LiveScene:
    """Everything drawn (module docstring). ``show`` is called from the simulation thread.

    Args:
        server: the viser server.
    """

    def __init__(self, server: viser.ViserServer):
        self.server = server
        server.scene.set_up_direction("+z")
        # Plain lights, no environment map and no shadows: a software-rendered tab (no
        # GPU) spends most of a frame on the map's image-based lighting (docs/live.md).
        server.scene.configure_environment_map(None)
        server.scene.configure_default_lights(True, cast_shadow=False)
        server.scene.add_light_hemisphere("/light", intensity=1.5)
        self._terrain_node = None
        self._boxes: list[viser.SceneNodeHandle] = []
        self._patch_centre = np.zeros(2)
        self._terrain: Terrain | None = None
        self._srb = self._ghost = None
        self._body: FullBodyNodes | None = None
        self._character: Character | None = None
        self.contacts = server.scene.add_point_cloud(
            "/contacts", np.zeros((1, 3)), CONTACT_COLOUR, point_size=0.04, point_shape="circle"
        )
        self.forces = server.scene.add_line_segments(
            "/forces", np.zeros((1, 2, 3)), CONTACT_COLOUR, thickness=0.012
        )
        self.push_arrow = server.scene.add_line_segments(
            "/push", np.zeros((1, 2, 3)), PUSH_COLOUR, thickness=0.03, visible=False
        )

    def set_terrain(self, terrain: Terrain, centre_xy: np.ndarray) -> None:
        """Draw ``terrain`` around ``centre_xy`` (replacing the patch drawn)."""
        self._terrain, self._patch_centre = terrain, np.asarray(centre_xy, dtype=float)[:2]
        vertices, faces = height_mesh(terrain, self._patch_centre)
        if self._terrain_node is not None:
            self._terrain_node.remove()
        self._terrain_node = self.server.scene.add_mesh_simple(
            "/terrain", vertices, faces, color=TERRAIN_COLOUR, flat_shading=True, **FLAT
        )

    def set_character(self, mass_kg: float, inertia_kgm2: np.ndarray, character: Character):
        """The SRB box, its ghost and (when the clip's character changes) the full body."""
        size = 2 * box_half_extents(mass_kg, inertia_kgm2)
        for node in (self._srb, self._ghost):
            if node is not None:
                node.remove()
        self._srb = self.server.scene.add_box("/srb", SRB_COLOUR, size, opacity=0.3, **FLAT)
        self._ghost = self.server.scene.add_box(
            "/ghost", GHOST_COLOUR, size, wireframe=True, **FLAT
        )
        if character is not self._character:
            if self._body is not None:
                self._body.remove()
            self._body = FullBodyNodes(self.server, character, "/body")
            self._character = character
        return self._srb

    def show_srb(self, snap: Snapshot, ghost: bool) -> None:
        """The SRB, its contacts, their forces and the push at ``snap``."""
        self._srb.position, self._srb.wxyz = snap.com_pos_m, quaternion_wxyz(snap.rot)
        _set_visible(self._ghost, ghost)
        if ghost:
            self._ghost.position = snap.tracking_com_pos_m
            self._ghost.wxyz = quaternion_wxyz(snap.tracking_rot)
        points = snap.contact_points_m.reshape(-1, 3)
        forces = snap.contact_force_n.reshape(-1, 3)
        active = np.linalg.norm(forces, axis=1) > 1e-6
        if active.any():
            ends = points[active] + FORCE_SCALE_M_PER_N * forces[active]
            self.contacts.points = points[active].astype(np.float32)
            self.forces.points = np.stack([points[active], ends], axis=1).astype(np.float32)
        _set_visible(self.contacts, bool(active.any()))
        _set_visible(self.forces, bool(active.any()))
        pushing = bool(np.linalg.norm(snap.push_force_n) > 0)
        if pushing:
            start = snap.push_point_m - 3 * FORCE_SCALE_M_PER_N * snap.push_force_n
            self.push_arrow.points = np.stack([start, snap.push_point_m])[None].astype(np.float32)
        _set_visible(self.push_arrow, pushing)
        if np.abs(snap.com_pos_m[:2] - self._patch_centre).max() > REDRAW_OFFSET_M:
            self.set_terrain(self._terrain, snap.com_pos_m[:2])

    def show_boxes(self, corners_m: list[np.ndarray]) -> None:
        """The boxes beside the character, each from its (8, 3) corners (bottom four
        first, ``srb_env.objects.box_corners_m``); nodes are added or removed to match."""
        while len(self._boxes) > len(corners_m):
            self._boxes.pop().remove()
        for k, corners in enumerate(corners_m):
            edge_x, edge_y = corners[1] - corners[0], corners[3] - corners[0]
            size = (np.linalg.norm(edge_x), np.linalg.norm(edge_y), corners[4, 2] - corners[0, 2])
            if k == len(self._boxes):
                self._boxes.append(self.server.scene.add_box(f"/box{k}", BOX_COLOUR, size, **FLAT))
            yaw = float(np.arctan2(edge_x[1], edge_x[0]))
            self._boxes[k].position = corners.mean(axis=0)
            self._boxes[k].wxyz = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))

    def show_body(self, q: np.ndarray | None) -> None:
        """The full body at ``q``, hidden when None."""
        if self._body is None:
            return
        self._body.set_visible(q is not None)
        if q is not None:
            self._body.show(q)


def _set_visible(node: viser.SceneNodeHandle, visible: bool) -> None:
    """Show or hide ``node``, sending nothing when that does not change it."""
    if node.visible != visible:
        node.visible = visible
