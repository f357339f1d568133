"""Rotations and forward kinematics (SPEC §1.3) against slow references and golden FK."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import motion, skeleton


def random_rotations(rng, shape):
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0, np.pi, size=shape + (1,))
    return skeleton.axis_angle_to_matrix(axis * angle)


def slow_fk(rotations, translation):
    """One frame, one joint at a time, accumulating global transforms as 4x4 matrices."""
    transforms = []
    for joint in range(24):
        local = np.eye(4)
        local[:3, :3] = rotations[joint]
        if joint == 0:
            local[:3, 3] = translation + skeleton.SMPL_J0
            transforms.append(local)
        else:
            local[:3, 3] = skeleton.SMPL_OFFSETS[joint]
            transforms.append(transforms[skeleton.SMPL_PARENTS[joint]] @ local)
    return np.stack([t[:3, 3] for t in transforms])


def test_rest_pose_gives_spec_rest_positions():
    rest = skeleton.forward_kinematics(np.broadcast_to(np.eye(3), (24, 3, 3)), np.zeros(3))
    np.testing.assert_allclose(rest, skeleton.rest_joint_positions(), atol=1e-12)
    np.testing.assert_allclose(rest[0], [-0.00217368, -0.24078914, 0.02858380])
    # left ankle = root + lhip + lknee + lankle offsets
    expected = skeleton.SMPL_J0 + skeleton.SMPL_OFFSETS[[1, 4, 7]].sum(0)
    np.testing.assert_allclose(rest[7], expected, atol=1e-12)


def test_bone_lengths_preserved_under_random_rotations():
    rng = np.random.default_rng(0)
    joints = skeleton.forward_kinematics(random_rotations(rng, (5, 24)), rng.normal(size=(5, 3)))
    parents = np.array(skeleton.SMPL_PARENTS[1:])
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, parents], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(np.linalg.norm(skeleton.SMPL_OFFSETS[1:], axis=-1), lengths.shape), atol=1e-12)


def test_fk_matches_slow_per_joint_loop_numpy_and_jit():
    rng = np.random.default_rng(1)
    rotations = random_rotations(rng, (3, 24))
    translation = rng.normal(size=(3, 3))
    expected = np.stack([slow_fk(r, t) for r, t in zip(rotations, translation)])
    np.testing.assert_allclose(skeleton.forward_kinematics(rotations, translation), expected, atol=1e-12)
    jitted = jax.jit(skeleton.forward_kinematics)(jnp.asarray(rotations, jnp.float32), jnp.asarray(translation, jnp.float32))
    chex.assert_shape(jitted, (3, 24, 3))
    chex.assert_type(jitted, jnp.float32)
    assert isinstance(jitted, jax.Array)
    np.testing.assert_allclose(np.asarray(jitted), expected, atol=2e-6)


def test_fk_matches_golden_smpl_joints(golden):
    joints = skeleton.smpl_poses_to_joints(golden["smpl_poses"].astype(np.float64), golden["smpl_trans"].astype(np.float64))
    np.testing.assert_allclose(joints, golden["joints"], atol=1e-5)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-5, np.pi])
def test_axis_angle_round_trip_near_zero_and_pi(angle):
    rng = np.random.default_rng(2)
    axis = rng.normal(size=(16, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    aa = axis * angle
    matrices = skeleton.axis_angle_to_matrix(aa)
    np.testing.assert_allclose(matrices @ np.swapaxes(matrices, -1, -2), np.broadcast_to(np.eye(3), matrices.shape), atol=1e-12)
    back = skeleton.matrix_to_axis_angle(matrices)
    # at angle pi, axis and -axis are the same rotation: compare matrices, and angles
    np.testing.assert_allclose(skeleton.axis_angle_to_matrix(back), matrices, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(back, axis=-1), angle, atol=1e-8)
    if angle < np.pi - 1e-3:
        np.testing.assert_allclose(back, aa, atol=1e-8)


def test_axis_angle_round_trip_in_jit_float32():
    rng = np.random.default_rng(3)
    aa = jnp.asarray(rng.normal(size=(100, 3)) * 0.9, jnp.float32)
    back = jax.jit(lambda a: skeleton.matrix_to_axis_angle(skeleton.axis_angle_to_matrix(a)))(aa)
    np.testing.assert_allclose(np.asarray(back), np.asarray(aa), atol=1e-5)


def test_orthonormalize():
    rng = np.random.default_rng(4)
    rotations = random_rotations(rng, (50,))
    noisy = rotations + 0.05 * rng.normal(size=rotations.shape)
    fixed = skeleton.orthonormalize(noisy)
    np.testing.assert_allclose(fixed @ np.swapaxes(fixed, -1, -2), np.broadcast_to(np.eye(3), fixed.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(fixed), 1.0, atol=1e-12)
    np.testing.assert_allclose(skeleton.orthonormalize(rotations), rotations, atol=1e-12)
    assert np.abs(fixed - rotations).max() < 0.2
    # a reflection is mapped to a proper rotation, not kept
    assert np.linalg.det(skeleton.orthonormalize(np.diag([-1.0, 1.0, 1.0]))) > 0


def test_frame_vector_pack_unpack():
    rng = np.random.default_rng(5)
    root, rotations, contacts = rng.normal(size=(7, 3)), random_rotations(rng, (7, 24)), rng.uniform(size=(7, 2))
    frames = motion.pack_frames(root, rotations, contacts)
    chex.assert_shape(frames, (7, motion.FRAME_DIM))
    r, rot, c = motion.unpack_frames(frames)
    np.testing.assert_array_equal(r, root)
    np.testing.assert_array_equal(rot, rotations)
    np.testing.assert_array_equal(c, contacts)
    assert motion.unpack_frames(frames[:, : motion.POSE_DIM])[2] is None
    np.testing.assert_allclose(motion.frames_to_joints(frames), skeleton.forward_kinematics(rotations, root))
    with pytest.raises(ValueError, match="219 or 221"):
        motion.unpack_frames(np.zeros((3, 100)))
