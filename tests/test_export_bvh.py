"""BVH writer and reader on the SMPL skeleton, checked against two independent parsers: `bvh`
(lenient) and `bvhio` (strict, with its own forward kinematics)."""
import bvhio
import chex
import numpy as np
import pytest
from bvh import Bvh
from export_helpers import channels_to_matrix, elementary_rotation, random_frames, random_rotations
from scipy.spatial.transform import Rotation

from rd_jax import motion, skeleton
from rd_jax.export import ExportError, bvh


def gimbal_lock_frames():
    """(4, 219) frames whose every joint sits at +-90 degrees pitch in the ZYX decomposition."""
    rng = np.random.default_rng(3)
    z, x = rng.uniform(-180, 180, size=(2, 4 * 24))
    pitch = np.where(np.arange(4 * 24) % 2 == 0, 90.0, -90.0)
    rotations = elementary_rotation("Z", z) @ elementary_rotation("Y", pitch) @ elementary_rotation("X", x)
    return motion.pack_frames(rng.normal(size=(4, 3)), rotations.reshape(4, 24, 3, 3)).astype(np.float32)


def test_depth_first_order_lists_every_joint_after_its_parent():
    order = bvh.depth_first_joints()
    assert sorted(order) == list(range(24)) and order[0] == 0
    for position, joint in enumerate(order[1:], start=1):
        assert order.index(skeleton.SMPL_PARENTS[joint]) < position


@pytest.mark.parametrize("case", ["random", "gimbal_lock", "half_turns"])
def test_matrix_to_euler_zyx_reproduces_the_rotation(case):
    rng = np.random.default_rng(0)
    if case == "random":
        rotations = random_rotations(rng, (200,))
    elif case == "gimbal_lock":
        rotations = motion.unpack_frames(gimbal_lock_frames())[1].reshape(-1, 3, 3).astype(np.float64)
    else:  # angle pi about random axes and about each coordinate axis
        axes = np.concatenate([np.eye(3), rng.normal(size=(20, 3))])
        rotations = skeleton.axis_angle_to_matrix(np.pi * axes / np.linalg.norm(axes, axis=-1, keepdims=True))
    angles = bvh.matrix_to_euler_zyx(rotations)
    chex.assert_shape(angles, (len(rotations), 3))
    assert np.all(np.abs(angles[:, 1]) <= np.pi / 2 + 1e-12)
    rebuilt = channels_to_matrix(bvh.ROTATION_CHANNELS, np.degrees(angles))
    np.testing.assert_allclose(rebuilt, rotations, atol=1e-7)


@pytest.mark.parametrize("fps", [20, 60])
def test_write_read_round_trip(tmp_path, fps):
    frames = np.concatenate([random_frames(np.random.default_rng(1), 30), gimbal_lock_frames()])
    path = bvh.write_bvh(tmp_path / "dance.bvh", frames, fps=fps)
    back, back_fps = bvh.read_bvh(path)
    chex.assert_shape(back, (34, 219))
    chex.assert_type(back, np.float32)
    assert back_fps == fps
    np.testing.assert_allclose(back, frames, atol=1e-5)


def test_spinning_root_gives_continuous_channels(tmp_path):
    """Two full turns about y and z: no 360-degree jumps in the written angles."""
    turns = np.linspace(0, 4 * np.pi, 60)
    rotations = np.broadcast_to(np.eye(3), (60, 24, 3, 3)).copy()
    rotations[:, 0] = skeleton.axis_angle_to_matrix(np.stack([np.zeros(60), 0.3 * np.ones(60), np.ones(60)], -1)
                                                    * turns[:, None] / np.hypot(0.3, 1.0))
    frames = motion.pack_frames(np.zeros((60, 3)), rotations)
    mocap = parse_with_bvh_package(bvh.write_bvh(tmp_path / "spin.bvh", frames))
    angles = np.array(mocap.frames_joint_channels("root", list(bvh.ROTATION_CHANNELS)))
    assert np.abs(np.diff(angles, axis=0)).max() < 30.0
    assert np.ptp(angles[:, 0]) > 600  # z really spins past +-180
    np.testing.assert_allclose(bvh.read_bvh(tmp_path / "spin.bvh")[0], frames, atol=1e-5)


def test_contacts_are_dropped(tmp_path):
    frames = random_frames(np.random.default_rng(2), 5, contacts=True)
    back, _ = bvh.read_bvh(bvh.write_bvh(tmp_path / "dance.bvh", frames))
    np.testing.assert_allclose(back, frames[:, :219], atol=1e-5)


def parse_with_bvh_package(path):
    with open(path) as handle:
        return Bvh(handle.read())


def test_independent_parser_reads_hierarchy_and_channels(tmp_path):
    frames = random_frames(np.random.default_rng(4), 12)
    mocap = parse_with_bvh_package(bvh.write_bvh(tmp_path / "dance.bvh", frames, fps=20))
    names = mocap.get_joints_names()
    assert names == [skeleton.SMPL_JOINT_NAMES[j] for j in bvh.depth_first_joints()]
    assert mocap.nframes == 12
    assert mocap.frame_time == pytest.approx(0.05)
    root, rotations, _ = motion.unpack_frames(frames)
    for name in names:
        joint = skeleton.SMPL_JOINT_NAMES.index(name)
        parent = mocap.joint_parent(name)
        assert (parent.name if parent is not None else None) == (
            skeleton.SMPL_JOINT_NAMES[skeleton.SMPL_PARENTS[joint]] if joint else None)
        expected_offset = np.zeros(3) if joint == 0 else skeleton.SMPL_OFFSETS[joint]
        np.testing.assert_allclose(mocap.joint_offset(name), 100 * expected_offset, atol=1e-5)
        channels = mocap.joint_channels(name)
        rotation_channels = [c for c in channels if c.endswith("rotation")]
        assert rotation_channels == ["Zrotation", "Yrotation", "Xrotation"]
        assert len(channels) == (6 if joint == 0 else 3)
        values = np.array(mocap.frames_joint_channels(name, rotation_channels))
        np.testing.assert_allclose(channels_to_matrix(rotation_channels, values), rotations[:, joint], atol=1e-5)
    positions = np.array(mocap.frames_joint_channels("root", ["Xposition", "Yposition", "Zposition"]))
    np.testing.assert_allclose(positions, 100 * (root + skeleton.SMPL_J0), atol=1e-4)  # the pelvis


def test_strict_parser_reads_hierarchy_channels_and_frame_time(tmp_path):
    """bvhio refuses anything between HIERARCHY and ROOT (BVH has no comment syntax)."""
    frames = random_frames(np.random.default_rng(8), 6)
    path = bvh.write_bvh(tmp_path / "dance.bvh", frames, fps=20)
    assert path.read_text().splitlines()[:2] == ["HIERARCHY", "ROOT root"]
    container = bvhio.readAsBvh(str(path))
    joints = [joint for joint, _, _ in container.Root.layout()]
    assert [joint.Name for joint in joints] == [skeleton.SMPL_JOINT_NAMES[j] for j in bvh.depth_first_joints()]
    assert len(joints) == skeleton.NUM_JOINTS
    assert container.FrameCount == 6 and container.FrameTime == pytest.approx(0.05)
    for joint in joints:
        positions = ["Xposition", "Yposition", "Zposition"] if joint.Name == "root" else []
        assert joint.Channels == positions + ["Zrotation", "Yrotation", "Xrotation"], joint.Name
        assert len(joint.Keyframes) == 6


def test_forward_kinematics_of_the_parsed_file_matches_frames_to_joints(tmp_path):
    """FK written here from the parser's offsets and channels only (centimetres -> metres)."""
    frames = random_frames(np.random.default_rng(5), 10)
    mocap = parse_with_bvh_package(bvh.write_bvh(tmp_path / "dance.bvh", frames))
    world_rotation, world_position = {}, {}
    for name in mocap.get_joints_names():  # parents come first in a BVH hierarchy
        channels = mocap.joint_channels(name)
        rotation_channels = [c for c in channels if c.endswith("rotation")]
        local = channels_to_matrix(rotation_channels, np.array(mocap.frames_joint_channels(name, rotation_channels)))
        offset = np.array(mocap.joint_offset(name)) / 100.0
        parent = mocap.joint_parent(name)
        if parent is None:
            xyz = np.array(mocap.frames_joint_channels(name, ["Xposition", "Yposition", "Zposition"])) / 100.0
            world_position[name], world_rotation[name] = offset + xyz, local
        else:
            world_position[name] = world_position[parent.name] + np.einsum(
                "tij,j->ti", world_rotation[parent.name], offset)
            world_rotation[name] = world_rotation[parent.name] @ local
    parsed_joints = np.stack([world_position[name] for name in skeleton.SMPL_JOINT_NAMES], axis=1)
    np.testing.assert_allclose(parsed_joints, motion.frames_to_joints(frames.astype(np.float64)), atol=1e-5)


def test_forward_kinematics_of_the_strict_parser_matches_frames_to_joints(tmp_path):
    """bvhio's own FK (its Euler reading, hierarchy and units; the root's position channels
    taken as its position): the joints are ours to 1e-5 m."""
    frames = random_frames(np.random.default_rng(9), 6)
    hierarchy = bvhio.readAsHierarchy(str(bvh.write_bvh(tmp_path / "dance.bvh", frames)))
    expected = motion.frames_to_joints(frames.astype(np.float64))
    for t in range(len(frames)):
        hierarchy.loadPose(t)
        world = {joint.Name: np.array(joint.PositionWorld) / 100.0 for joint, _, _ in hierarchy.layout()}
        np.testing.assert_allclose(np.stack([world[name] for name in skeleton.SMPL_JOINT_NAMES]), expected[t],
                                   atol=1e-5, err_msg=f"frame {t}")


def test_reader_accepts_metres_and_another_rotation_order(tmp_path):
    """A hand-made variant: lengths in metres, channels Xrotation Yrotation Zrotation, and the
    root OFFSET at the rest pelvis with the translation in its channels (as files were written
    before the zero root OFFSET): OFFSET + position channels is the pelvis."""
    frames = random_frames(np.random.default_rng(6), 8)
    root, rotations, _ = motion.unpack_frames(frames.astype(np.float64))
    header = bvh.write_bvh(tmp_path / "cm.bvh", frames).read_text().split("MOTION")[0]
    lines = []
    for line in header.splitlines():
        if line.strip().startswith("OFFSET"):
            values = [float(v) / 100 for v in line.split()[1:]] if lines[-2] != "ROOT root" else skeleton.SMPL_J0
            line = line.split("OFFSET")[0] + "OFFSET " + " ".join(f"{v:.8f}" for v in values)
        lines.append(line.replace("Zrotation Yrotation Xrotation", "Xrotation Yrotation Zrotation"))
    order = bvh.depth_first_joints()
    # scipy's intrinsic "XYZ" is R = Rx Ry Rz, the BVH reading of that channel order
    angles = Rotation.from_matrix(rotations[:, order].reshape(-1, 3, 3)).as_euler("XYZ", degrees=True)
    values = np.concatenate([root, angles.reshape(8, -1)], axis=1)
    body = ["MOTION", "Frames: 8", "Frame Time: 0.0333333"] + [" ".join(f"{v:.8f}" for v in row) for row in values]
    path = tmp_path / "metres_xyz.bvh"
    path.write_text("\n".join(lines + body) + "\n")
    back, fps = bvh.read_bvh(path)
    assert fps == 30.0
    np.testing.assert_allclose(back, frames, atol=1e-5)


@pytest.fixture
def written_text(tmp_path):
    return bvh.write_bvh(tmp_path / "good.bvh", random_frames(np.random.default_rng(7), 3)).read_text()


@pytest.mark.parametrize("edit, message", [
    (lambda text: text.replace("JOINT lknee", "JOINT LeftKnee"), "not the SMPL skeleton"),
    (lambda text: text.replace("JOINT lhip", "JOINT rhip_tmp").replace("JOINT rhip\n", "JOINT lhip\n")
     .replace("JOINT rhip_tmp", "JOINT rhip"), "has parent"),
    (lambda text: text.rsplit("\n", 2)[0] + "\n", "header says 3 frames"),
    (lambda text: text.replace("Frames: 3", "Frames: 4"), "header says 4 frames"),
    (lambda text: text.replace("Frame Time: 0.05000000", "Frame Time: 0"), "Frame Time must be positive"),
    (lambda text: text.replace("HIERARCHY", "HIERARCHIE"), "not a BVH file"),
])
def test_reader_rejects_files_that_are_not_smpl_bvh(tmp_path, written_text, edit, message):
    path = tmp_path / "bad.bvh"
    path.write_text(edit(written_text))
    with pytest.raises(ExportError, match=message) as error:
        bvh.read_bvh(path)
    assert str(path) in str(error.value)


def test_reader_rejects_a_file_in_another_unit(tmp_path, written_text):
    path = tmp_path / "inches.bvh"
    path.write_text("\n".join(
        line.split("OFFSET")[0] + "OFFSET " + " ".join(f"{float(v) / 2.54:.6f}" for v in line.split()[1:])
        if line.strip().startswith("OFFSET") else line for line in written_text.splitlines()))
    with pytest.raises(ExportError, match="expected metres or centimetres"):
        bvh.read_bvh(path)


def test_missing_file_is_reported(tmp_path):
    with pytest.raises(ExportError, match="no such BVH file"):
        bvh.read_bvh(tmp_path / "absent.bvh")


def test_writer_rejects_nan_and_leaves_no_file(tmp_path):
    frames = random_frames(np.random.default_rng(8), 4)
    frames[2, 7] = np.nan
    with pytest.raises(ExportError, match="NaN"):
        bvh.write_bvh(tmp_path / "dance.bvh", frames)
    assert list(tmp_path.iterdir()) == []
