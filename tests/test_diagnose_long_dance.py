"""experiments/diagnose_long_dance.py: the torso lean split into its root and spine parts."""
import pathlib
import sys

import numpy as np

from rd_jax import motion, skeleton

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
import diagnose_long_dance as diagnose  # noqa: E402

REST_TILT = np.degrees(np.arccos(diagnose.REST_TORSO[1] / np.linalg.norm(diagnose.REST_TORSO)))


def frame(turns: dict) -> np.ndarray:
    """(221,) a frame at the origin with joint -> (3,) axis-angle turns, identity elsewhere."""
    rotations = np.tile(np.eye(3), (24, 1, 1))
    for joint, axis_angle in turns.items():
        rotations[joint] = rotations[joint] @ skeleton.axis_angle_to_matrix(np.asarray(axis_angle, float))
    return np.asarray(motion.pack_frames(np.zeros(3), rotations, np.zeros(2)))


def test_lean_parts_split_the_root_from_the_spine():
    pitch, yaw = np.radians(20.0), np.radians(90.0)
    frames = np.stack([frame({}), frame({0: [pitch, 0, 0]}), frame({3: [pitch, 0, 0]})])
    turned = frame({0: [0, yaw, 0]})[None]
    turned[0, motion.ROTATIONS] = (skeleton.axis_angle_to_matrix(np.array([0, yaw, 0]))
                                   @ skeleton.axis_angle_to_matrix(np.array([pitch, 0, 0]))).ravel().tolist() + \
        [*np.eye(3).ravel()] * 23
    parts = diagnose.lean_parts(np.concatenate([frames, turned]), np.tile(np.eye(3), (24, 1, 1)))
    reference = skeleton.forward_kinematics(motion.unpack_frames(frames)[1], np.zeros((3, 3)))
    torso = reference[:, 12] - reference[:, 0]
    tilt = np.degrees(np.arccos(torso[:, 1] / np.linalg.norm(torso, axis=1)))
    np.testing.assert_allclose(parts["tilt"][:3], tilt, atol=1e-6)
    # the rest pose: every part is the rest pose's own 4.6-degree line, nothing turned
    np.testing.assert_allclose([parts[k][0] for k in ("tilt", "root_only", "spine_only")], REST_TILT, atol=1e-6)
    np.testing.assert_allclose(parts["root_up"][[0, 2]], 0.0, atol=1e-6)
    # the root pitched 20 deg forward: the lean is the root's, the spine stays at rest
    np.testing.assert_allclose(parts["root_up"][1], 20.0, atol=1e-6)
    np.testing.assert_allclose(parts["root_only"][1], parts["tilt"][1], atol=1e-6)
    np.testing.assert_allclose(parts["spine_only"][1], REST_TILT, atol=1e-6)
    assert "joint_0" not in parts  # the root: root_up
    assert parts["forward"][1] > parts["forward"][0] + 19.0
    # the spine's first joint bent 20 deg: the lean is the spine's, the root stays upright
    np.testing.assert_allclose(parts["spine_only"][2], parts["tilt"][2], atol=1e-6)
    np.testing.assert_allclose(parts["root_only"][2], REST_TILT, atol=1e-6)
    np.testing.assert_allclose([parts["joint_3"][2], parts["joint_6"][2]], [20.0, 0.0], atol=1e-6)
    # the same pitch after a quarter turn: the same lean in the heading frame, turned in the world
    np.testing.assert_allclose([parts["forward"][3], parts["left"][3]], [parts["forward"][1], parts["left"][1]],
                               atol=1e-6)
    np.testing.assert_allclose(parts["world_x"][3], parts["world_z"][1], atol=1e-6)
    np.testing.assert_allclose(parts["heading_abs"], [0.0, 0.0, 0.0, 90.0], atol=1e-6)
