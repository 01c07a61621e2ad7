"""BVH path: parser, loader (units, axes, resampling), character, writer round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from srb_env.bvh.format import (
    POSITION_CHANNELS,
    ROTATION_CHANNELS,
    euler_to_matrix,
    format_bvh,
    matrix_to_euler,
)
from srb_env.bvh.geometry import UNIT_CONVENTIONS
from srb_env.motion import (
    BvhFile,
    BvhFormatError,
    BvhJoint,
    Motion,
    MotionFormatError,
    guess_scale,
    load_bvh_motion,
    load_deepmimic_motion,
    load_motion,
    parse_bvh,
    read_bvh,
    write_bvh,
)
from tests.conftest import CMU_BVH

SMALL_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 10 -5 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT LeftLeg
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tJOINT LeftFoot
\t\t\t{
\t\t\t\tOFFSET 0 -40 0
\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\tJOINT LeftToe
\t\t\t\t{
\t\t\t\t\tOFFSET 0 -5 12
\t\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\t\tEnd Site
\t\t\t\t\t{
\t\t\t\t\t\tOFFSET 0 0 5
\t\t\t\t\t}
\t\t\t\t}
\t\t\t}
\t\t}
\t}
\tJOINT RightUpLeg
\t{
\t\tOFFSET -10 -5 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT RightLeg
\t\t{
\t\t\tOFFSET 0 -40 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tJOINT RightFoot
\t\t\t{
\t\t\t\tOFFSET 0 -40 0
\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\tJOINT RightToe
\t\t\t\t{
\t\t\t\t\tOFFSET 0 -5 12
\t\t\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\t\t\tEnd Site
\t\t\t\t\t{
\t\t\t\t\t\tOFFSET 0 0 5
\t\t\t\t\t}
\t\t\t\t}
\t\t\t}
\t\t}
\t}
\tJOINT Spine
\t{
\t\tOFFSET 0 20 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0 50 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 20 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
"""
SMALL_WIDTH = 6 + 3 * 10
SMALL_FRAMES = ["0 95 0 " + " ".join(f"{k * 0.5 + f:g}" for k in range(33)) for f in range(3)]


def small_text(frames: list[str] | None = None, header: str = SMALL_BVH) -> str:
    return header + "\n".join(SMALL_FRAMES if frames is None else frames) + "\n"


def write(tmp_path: Path, text: str, name: str = "clip.bvh") -> Path:
    path = tmp_path / name
    path.write_bytes(text.encode())
    return path


@pytest.fixture(scope="module")
def cmu() -> Motion:
    return load_bvh_motion(CMU_BVH)


# --- the CMU clip ---------------------------------------------------------------------------


def test_cmu_clip_loads_with_its_units_rate_and_joints(cmu: Motion) -> None:
    bvh = read_bvh(CMU_BVH)
    assert len(bvh.joints) == 31
    assert bvh.num_frames == 1247
    assert 1 / bvh.frame_time_s == pytest.approx(120, rel=1e-4)
    assert guess_scale(bvh) == pytest.approx(0.0564, abs=2e-4)
    assert cmu.num_frames == 1247
    assert cmu.dt_s == bvh.frame_time_s
    assert not cmu.loop
    model = cmu.character.model
    assert model.njoints == 32  # universe + 31 joints, all with rotation channels
    assert model.nq == 7 + 4 * 30


def test_cmu_body_is_human_sized_with_exact_mass(cmu: Motion) -> None:
    model = cmu.character.model
    data = model.createData()
    assert cmu.character.mass_kg == pytest.approx(70.0, rel=1e-12)
    assert pin.computeTotalMass(model) == pytest.approx(70.0, rel=1e-12)
    q0 = cmu.q[0]
    com = pin.centerOfMass(model, data, q0)
    assert 0.8 < com[2] < 1.1
    pin.framesForwardKinematics(model, data, q0)
    contacts = np.array(
        [data.oMf[int(f)].translation for f in cmu.character.contact_frame_ids().ravel()]
    )
    # Head-top (the Head's End Site, below the vertex) over the soles while standing:
    # CMU's skeleton has a short trunk, so this is ~1.4 m while its legs suit ~1.7 m.
    head = data.oMf[model.getFrameId("Head")].translation[2]
    assert 1.25 < head - contacts[:, 2].min() < 1.9
    ag = pin.computeCentroidalMap(model, data, q0)
    assert ag.shape == (6, model.nv)
    assert np.isfinite(ag).all()
    pin.ccrba(model, data, q0, cmu.v[0])
    assert data.Ig.mass == pytest.approx(70.0)
    assert np.all(np.linalg.eigvalsh(data.Ig.inertia) > 0)


def test_cmu_feet_found_and_on_the_ground(cmu: Motion) -> None:
    character = cmu.character
    assert [f.body_frame for f in character.feet] == ["LeftAnkle", "RightAnkle"]
    model, data = character.model, character.model.createData()
    for frame in (0, cmu.num_frames - 1):  # standing still at both ends
        pin.framesForwardKinematics(model, data, cmu.q[frame])
        for foot in character.feet:
            toe, heel = (data.oMf[character.frame_id(n)].translation for n in foot.contact_frames)
            assert -0.03 < min(toe[2], heel[2]) < 0.06  # one sole point near z = 0
            assert max(toe[2], heel[2]) < 0.12
            assert 0.12 < np.linalg.norm((toe - heel)[:2]) < 0.35  # a foot's length


def test_cmu_z_up_and_resampling(cmu: Motion) -> None:
    # The root is ~0.96 m above the floor along world z (the file's y).
    assert cmu.q[0, 2] == pytest.approx(17.0973 * UNIT_CONVENTIONS["cmu"], rel=1e-9)
    resampled = load_bvh_motion(CMU_BVH, target_fps=30)
    assert resampled.dt_s == pytest.approx(1 / 30)
    assert resampled.num_frames == int((cmu.num_frames - 1) * cmu.dt_s * 30 + 1e-9) + 1
    model = cmu.character.model
    # 30 fps frame k sits at 120 fps frame 4k (times 0.0083333 s apart, nearly 1/120).
    for k in (0, 50, 100):
        gap = pin.difference(model, resampled.q[k], cmu.q[4 * k])
        assert np.linalg.norm(gap) < 0.05


def test_cmu_write_read_round_trip(cmu: Motion, tmp_path: Path) -> None:
    short = Motion("cmu_short", cmu.source, cmu.character, cmu.dt_s, cmu.q[::25].copy(), False)
    for order in ("ZYX", "ZXY"):
        back = load_bvh_motion(write_bvh(tmp_path / "cmu.bvh", short, rotation_order=order))
        assert back.character.model.nq == short.character.model.nq
        assert_same_poses(short, back)
    # centimetres: the unit guess finds them
    back_cm = load_bvh_motion(write_bvh(tmp_path / "cm.bvh", short, units_per_m=100.0))
    assert_same_poses(short, back_cm)


# --- writer round trip for the DeepMimic humanoid ---------------------------------------------


def joint_poses(motion: Motion) -> dict[str, np.ndarray]:
    """Per joint name, (T, 4, 4) world placements."""
    model = motion.character.model
    data = model.createData()
    out: dict[str, list[np.ndarray]] = {}
    for q in motion.q:
        pin.forwardKinematics(model, data, q)
        for j in range(1, model.njoints):
            out.setdefault(model.names[j], []).append(data.oMi[j].homogeneous.copy())
    return {name: np.array(mats) for name, mats in out.items()}


def assert_same_poses(a: Motion, b: Motion) -> None:
    assert a.num_frames == b.num_frames
    assert b.dt_s == pytest.approx(a.dt_s, abs=1e-9)
    pa, pb = joint_poses(a), joint_poses(b)
    assert set(pa) == set(pb)
    for name in pa:
        np.testing.assert_allclose(pb[name][:, :3, 3], pa[name][:, :3, 3], atol=1e-6)
        np.testing.assert_allclose(pb[name][:, :3, :3], pa[name][:, :3, :3], atol=1e-6)


def test_deepmimic_walk_write_read_round_trip(tmp_path: Path) -> None:
    walk = load_deepmimic_motion("walk")
    path = write_bvh(tmp_path / "walk.bvh", walk, rotation_order="ZXY")
    text = path.read_text()
    assert text.startswith("HIERARCHY\nROOT root\n")
    assert "\nMOTION\nFrames: 39\nFrame Time:" in text
    # Three rotation channels on every joint, hinges too: Blender rejects fewer.
    assert "CHANNELS 1 " not in text
    assert text.count("CHANNELS 3 ") == walk.character.model.njoints - 2
    assert not list(tmp_path.glob(".*"))  # the temporary file was renamed
    back = load_motion(path)
    assert guess_scale(read_bvh(path)) == 1.0
    assert_same_poses(walk, back)
    assert back.character.mass_kg == pytest.approx(70.0)
    assert [f.body_frame for f in back.character.feet] == ["left_ankle", "right_ankle"]


def test_load_motion_dispatch(tmp_path: Path) -> None:
    assert load_motion("walk").name == "walk"
    assert load_motion(write(tmp_path, small_text())).num_frames == 3
    with pytest.raises(ValueError, match="cannot tell the format"):
        load_motion(tmp_path / "clip.fbx")


# --- the small synthetic file ---------------------------------------------------------------


def test_small_file_units_axes_and_euler(tmp_path: Path) -> None:
    motion = load_bvh_motion(write(tmp_path, small_text()), total_mass_kg=60.0)
    bvh = parse_bvh(small_text())
    assert guess_scale(bvh) == 0.01  # rest height 165 units: centimetres
    model = motion.character.model
    assert motion.character.mass_kg == pytest.approx(60.0, rel=1e-12)
    # root position (0, 95, 0) cm y-up -> (0, 0, 0.95) m z-up
    np.testing.assert_allclose(motion.q[0, :3], [0.0, 0.0, 0.95], atol=1e-12)
    # LeftLeg rotation: channels Z X Y with values (a, b, c): Rz(a) Rx(b) Ry(c) in y-up.
    values = bvh.data[1, bvh.channel_columns(bvh.joint_index("LeftLeg"))]
    a, b, c = np.radians(values)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    ry = np.array([[np.cos(c), 0, np.sin(c)], [0, 1, 0], [-np.sin(c), 0, np.cos(c)]])
    conv = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    data = model.createData()
    pin.forwardKinematics(model, data, motion.q[1])
    joint = model.getJointId("LeftLeg")
    np.testing.assert_allclose(data.liMi[joint].rotation, conv @ rz @ rx @ ry @ conv.T, atol=1e-12)
    np.testing.assert_allclose(data.liMi[joint].translation, [0.0, 0.0, -0.40], atol=1e-12)


def test_foot_joints_override_and_unknown_names(tmp_path: Path) -> None:
    path = write(tmp_path, small_text())
    motion = load_bvh_motion(
        path, foot_joints={"left": ("LeftFoot", None), "right": ("RightFoot", "RightToe")}
    )
    assert motion.character.feet[0].body_frame == "LeftFoot"
    with pytest.raises(ValueError, match=r"clip\.bvh.*'LeftAnkle', which is not a joint"):
        load_bvh_motion(
            path, foot_joints={"left": ("LeftAnkle", None), "right": ("RightFoot", None)}
        )
    no_feet = small_text().replace("LeftFoot", "LeftPart").replace("LeftToe", "LeftTip")
    with pytest.raises(ValueError, match="no left foot joint found"):
        load_bvh_motion(write(tmp_path, no_feet, "nofeet.bvh"))


def test_mixed_line_ends_and_tabs_parse_the_same() -> None:
    lines = small_text().split("\n")
    mixed = "".join(line + ("\r\n", "\n", "\r")[k % 3] for k, line in enumerate(lines))
    a, b = parse_bvh(small_text()), parse_bvh(mixed.replace("\t", "  \t "))
    assert [j.name for j in a.joints] == [j.name for j in b.joints]
    np.testing.assert_array_equal(a.data, b.data)
    np.testing.assert_array_equal(a.frame_lines, b.frame_lines)


def test_joint_position_channels_at_offset_are_ignored_else_rejected(tmp_path: Path) -> None:
    header = SMALL_BVH.replace(
        "OFFSET 0 20 0\n\t\tCHANNELS 3 Zrotation",
        "OFFSET 0 20 0\n\t\tCHANNELS 6 Xposition Yposition Zposition Zrotation",
    )
    spine_col = 6 + 3 * 8  # after root and the two legs
    frames = [f.split() for f in SMALL_FRAMES]
    for row in frames:
        row[spine_col:spine_col] = ["0", "20", "0"]
    ok = load_bvh_motion(write(tmp_path, small_text([" ".join(r) for r in frames], header)))
    assert ok.character.model.nq == 7 + 4 * 10
    frames[2][spine_col + 1] = "27"
    with pytest.raises(BvhFormatError, match=r"clip\.bvh:\d+: frame 2: Spine\.Yposition"):
        load_bvh_motion(write(tmp_path, small_text([" ".join(r) for r in frames], header)))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda t: t.replace(
                "Zrotation Xrotation Yrotation\n\t\tJOINT LeftLeg", "Zrot X Y\n\t\tJOINT LeftLeg"
            ),
            r"^bad\.bvh:9: joint 'LeftUpLeg': unknown channel 'Zrot'",
        ),
        (
            lambda t: t.replace("Frames: 3", "Frames: 0"),
            r":\d+: 'Frames: 0': the file has no frames",
        ),
        (lambda t: t[: t.index("\tJOINT Spine")], r":\d+: hierarchy ends"),
        (
            lambda t: t.replace("\t\t\t}\n\t\t}\n\t}\n}\nMOTION", "\t\t\t}\n\t\t}\n\t}\nMOTION"),
            r"hierarchy ends \(at MOTION\)",
        ),
        (
            lambda t: t.replace("OFFSET 0 -40 0", "OFFSET 0 -40", 1),
            r":\d+: joint 'LeftLeg' OFFSET component z: 'CHANNELS'",
        ),
        (
            lambda t: t.replace("Frame Time: 0.0333333", "Frame Time: 0"),
            r"frame time 0 s must be > 0",
        ),
    ],
)
def test_malformed_hierarchies_name_the_line(edit, message: str) -> None:
    with pytest.raises(BvhFormatError, match=message):
        parse_bvh(edit(small_text()), "bad.bvh")


def test_errors_are_motion_format_errors_with_the_file_name(tmp_path: Path) -> None:
    path = write(tmp_path, small_text(SMALL_FRAMES[:2]))
    with pytest.raises(MotionFormatError, match=rf"^{path}:\d+: truncated: 'Frames: 3'"):
        load_bvh_motion(path)


# --- property tests ---------------------------------------------------------------------------

names = st.from_regex(r"[A-Za-z][A-Za-z0-9_:]{0,11}", fullmatch=True)
coords = st.floats(-100, 100, allow_nan=False).map(lambda v: round(v, 6))
vectors = st.tuples(coords, coords, coords).map(np.array)


@st.composite
def bvh_files(draw: st.DrawFn) -> BvhFile:
    count = draw(st.integers(1, 8))
    joint_names = draw(st.lists(names, min_size=count, max_size=count, unique=True))
    # parents[k] < k, built depth-first: each joint hangs from the previous one or an ancestor.
    parents: list[int | None] = [None]
    for k in range(1, count):
        chain = [k - 1]
        while parents[chain[-1]] is not None:
            chain.append(parents[chain[-1]])
        parents.append(draw(st.sampled_from(chain)))
    joints = []
    for k, name in enumerate(joint_names):
        rotations = draw(st.permutations(ROTATION_CHANNELS))[: draw(st.integers(0 if k else 1, 3))]
        positions = tuple(draw(st.permutations(POSITION_CHANNELS))) if k == 0 else ()
        channels = tuple(draw(st.permutations(positions + tuple(rotations))))
        end = draw(st.one_of(st.none(), vectors))
        joints.append(BvhJoint(name, parents[k], draw(vectors), channels, end, 0))
    width = sum(len(j.channels) for j in joints)
    frames = draw(st.integers(1, 5))
    values = draw(st.lists(coords, min_size=width * frames, max_size=width * frames))
    data = np.array(values).reshape(frames, width)
    return BvhFile("<random>", tuple(joints), 1 / 120, data, np.arange(frames))


@settings(max_examples=60, deadline=None)
@given(bvh_files())
def test_random_hierarchies_survive_format_and_parse(bvh: BvhFile) -> None:
    back = parse_bvh(format_bvh(bvh))
    assert [(j.name, j.parent, j.channels) for j in back.joints] == [
        (j.name, j.parent, j.channels) for j in bvh.joints
    ]
    for a, b in zip(bvh.joints, back.joints, strict=True):
        np.testing.assert_allclose(b.offset, a.offset, atol=1e-9)
        has_children = any(j.parent == bvh.joints.index(a) for j in bvh.joints)
        if a.end_site is not None:
            np.testing.assert_allclose(b.end_site, a.end_site, atol=1e-9)
        elif not has_children:  # written as a zero End Site, as Blender expects
            np.testing.assert_array_equal(b.end_site, np.zeros(3))
    np.testing.assert_allclose(back.data, bvh.data, atol=1e-9)
    assert back.frame_time_s == pytest.approx(bvh.frame_time_s, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(
    st.permutations("XYZ").map("".join),
    st.lists(st.floats(-179.9, 179.9), min_size=3, max_size=3),
)
def test_random_euler_angles_round_trip(axes: str, angles: list[float]) -> None:
    rot = euler_to_matrix(np.array([angles]), axes)
    back = matrix_to_euler(rot, axes)
    np.testing.assert_allclose(euler_to_matrix(back, axes), rot, atol=1e-9)
    assert abs(back[0, 1]) <= 90 + 1e-9
    # intrinsic, in channel order: the product of the single-axis rotations
    product = np.eye(3)
    for axis, angle in zip(axes, angles, strict=True):
        product = product @ euler_to_matrix(np.array([[angle]]), axis)[0]
    np.testing.assert_allclose(rot[0], product, atol=1e-12)


frame_rows = st.integers(0, len(SMALL_FRAMES) - 1)
FIRST_FRAME_LINE = SMALL_BVH.count("\n") + 1


@settings(max_examples=30, deadline=None)
@given(frame_rows, st.integers(1, SMALL_WIDTH - 1).filter(lambda n: n != SMALL_WIDTH))
def test_wrong_column_count_names_the_line(row: int, keep: int) -> None:
    frames = list(SMALL_FRAMES)
    frames[row] = " ".join(frames[row].split()[:keep])
    with pytest.raises(
        BvhFormatError, match=rf"^bad\.bvh:{FIRST_FRAME_LINE + row}: frame {row} has {keep} values"
    ):
        parse_bvh(small_text(frames), "bad.bvh")


@settings(max_examples=30, deadline=None)
@given(frame_rows, st.integers(0, SMALL_WIDTH - 1), st.sampled_from(["nan", "inf", "-inf", "NaN"]))
def test_non_finite_value_names_the_line_and_channel(row: int, column: int, bad: str) -> None:
    frames = list(SMALL_FRAMES)
    words = frames[row].split()
    words[column] = bad
    frames[row] = " ".join(words)
    with pytest.raises(
        BvhFormatError,
        match=rf"^bad\.bvh:{FIRST_FRAME_LINE + row}: frame {row}: .*column {column}\)",
    ):
        parse_bvh(small_text(frames), "bad.bvh")


@settings(max_examples=20, deadline=None)
@given(st.integers(0, len(SMALL_FRAMES) - 1))
def test_truncated_frames_are_reported(keep: int) -> None:
    with pytest.raises(BvhFormatError, match=rf"truncated: 'Frames: 3' .* only {keep} frame lines"):
        parse_bvh(small_text(SMALL_FRAMES[:keep]), "bad.bvh")


def test_extra_frames_are_reported() -> None:
    with pytest.raises(
        BvhFormatError, match=rf":{FIRST_FRAME_LINE + 3}: 'Frames: 3' .* 4 frame lines"
    ):
        parse_bvh(small_text([*SMALL_FRAMES, SMALL_FRAMES[0]]), "bad.bvh")
