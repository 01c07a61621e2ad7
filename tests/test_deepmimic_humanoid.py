"""The DeepMimic humanoid as a pinocchio model: mass, COM of a known pose, centroidal terms."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from srb_env.character.builder import LinkSpec, build_model
from srb_env.character.shapes import box_inertia, capsule_inertia, cylinder_inertia, sphere_inertia

# Per link, from humanoid.urdf (4x lengths): mass, joint height above its parent's joint,
# and COM height above its own joint, in the upright neutral pose; plus forward offsets.
# Counted twice: the legs and arms.
_URDF = {  # name: (mass, joint_dz, com_dz, joint_dx, com_dx, parent, twice)
    "root": (6.0, 0.0, 0.28, 0.0, 0.0, None, False),
    "chest": (14.0, 0.944604, 0.48, 0.0, 0.0, "root", False),
    "neck": (2.0, 0.895576, 0.70, 0.0, 0.0, "chest", False),
    "hip": (4.5, 0.0, -0.84, 0.0, 0.0, "root", True),
    "knee": (3.0, -1.686184, -0.80, 0.0, 0.0, "hip", True),
    "ankle": (1.0, -1.639480, -0.09, 0.0, 0.18, "knee", True),
    "shoulder": (1.5, 0.974, -0.56, -0.0962, 0.0, "chest", True),
    "elbow": (1.0, -1.099152, -0.48, 0.0, 0.0, "shoulder", True),
    "wrist": (0.5, -1.035788, 0.0, 0.0, 0.0, "elbow", True),
}


def _hand_com(root_height_m: float) -> np.ndarray:
    joint_z, joint_x, total, moment = {}, {}, 0.0, np.zeros(2)
    for name, (mass, jz, cz, jx, cx, parent, twice) in _URDF.items():
        joint_z[name] = (joint_z[parent] if parent else 0.0) + 0.25 * jz
        joint_x[name] = (joint_x[parent] if parent else 0.0) + 0.25 * jx
        weight = mass * (2 if twice else 1)
        total += weight
        moment += weight * np.array([joint_x[name] + 0.25 * cx, joint_z[name] + 0.25 * cz])
    x, z = moment / total
    return np.array([x, 0.0, root_height_m + z])


def test_total_mass_is_45_kg(humanoid):
    assert humanoid.mass_kg == pytest.approx(45.0)
    assert humanoid.model.nq == 43
    assert humanoid.model.nv == 34


def test_com_of_upright_neutral_pose_matches_hand_computation(humanoid):
    model = humanoid.model
    q = pin.neutral(model)
    q[2] = 0.9
    com = pin.centerOfMass(model, model.createData(), q)
    np.testing.assert_allclose(com, _hand_com(0.9), atol=1e-9)


def test_neutral_pose_stands_upright_on_its_soles(humanoid):
    model, data = humanoid.model, humanoid.model.createData()
    q = pin.neutral(model)
    pin.framesForwardKinematics(model, data, q)
    toe, heel = (data.oMf[humanoid.frame_id(n)].translation for n in ("left_toe", "left_heel"))
    head = data.oMf[humanoid.frame_id("neck")].translation
    assert toe[2] == pytest.approx(heel[2])
    assert toe[2] < -0.8
    assert toe[0] > heel[0]  # toes point along +x
    assert head[2] > 0.4  # the neck is above the root: z is up
    right_toe = data.oMf[humanoid.frame_id("right_toe")].translation
    assert right_toe[1] < 0 < toe[1]  # y points to the character's left


def test_centroidal_map_and_ccrba_agree(humanoid):
    model, data = humanoid.model, humanoid.model.createData()
    rng = np.random.default_rng(0)
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    v = rng.normal(size=model.nv)
    ag = pin.computeCentroidalMap(model, data, q)
    momentum = ag @ v
    pin.ccrba(model, data, q, v)
    np.testing.assert_allclose(data.hg.vector, momentum, atol=1e-10)
    # The linear part is m times the COM velocity.
    pin.centerOfMass(model, data, q, v)
    np.testing.assert_allclose(momentum[:3], 45.0 * data.vcom[0], atol=1e-10)
    inertia = data.Ig.inertia
    assert np.all(np.linalg.eigvalsh(inertia) > 0)


def test_inertias_come_from_shapes_not_placeholders(humanoid):
    chest = humanoid.model.inertias[humanoid.model.getJointId("chest")]
    # Solid sphere of 14 kg and radius 0.11 m (0.44 / 4).
    np.testing.assert_allclose(np.diag(chest.inertia), 0.4 * 14 * 0.11**2)


@pytest.mark.parametrize("size", [np.array([0.3, 0.2, 0.1]), np.array([1.0, 1.0, 1.0])])
def test_box_inertia_matches_point_cloud(size):
    rng = np.random.default_rng(1)
    points = (rng.random((200_000, 3)) - 0.5) * size
    cloud = np.diag(
        [
            np.mean(points[:, 1] ** 2 + points[:, 2] ** 2),
            np.mean(points[:, 0] ** 2 + points[:, 2] ** 2),
            np.mean(points[:, 0] ** 2 + points[:, 1] ** 2),
        ]
    )
    np.testing.assert_allclose(box_inertia(1.0, size), cloud, rtol=2e-2)


def test_capsule_inertia_limits():
    # No cylinder: a sphere; no radius relative to length: a thin rod of the cylinder.
    np.testing.assert_allclose(capsule_inertia(2.0, 0.3, 0.0), sphere_inertia(2.0, 0.3))
    np.testing.assert_allclose(
        capsule_inertia(2.0, 1e-4, 1.0), cylinder_inertia(2.0, 1e-4, 1.0), rtol=1e-3
    )


def test_builder_rejects_bad_links():
    root = LinkSpec("root", None, "free", np.zeros(3), 1.0, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="parent 'nope'"):
        build_model(
            [root, LinkSpec("a", "nope", "spherical", np.zeros(3), 1.0, np.zeros(3), np.eye(3))],
            "m",
        )
    with pytest.raises(ValueError, match="joint kind 'ball'"):
        build_model(
            [root, LinkSpec("a", "root", "ball", np.zeros(3), 1.0, np.zeros(3), np.eye(3))], "m"
        )
    with pytest.raises(ValueError, match="mass -1"):
        build_model(
            [LinkSpec("root", None, "free", np.zeros(3), -1.0, np.zeros(3), np.eye(3))], "m"
        )
