"""rd_jax.plausibility and the rollout's per-step constraints, on frames with known answers."""
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import motion, plausibility, skeleton
from rd_jax.generation.corrections import constrain_frames


def rest_frame(root=(0.0, 1.0, 0.0), contacts=(1.0, 1.0)) -> np.ndarray:
    """A float32 rest-pose frame."""
    rotations = np.broadcast_to(np.eye(3), (24, 3, 3))
    return motion.pack_frames(np.asarray(root, np.float64), rotations, np.asarray(contacts, np.float64)).astype(np.float32)


def ankles(frame):
    return motion.frames_to_joints(frame)[list(plausibility.ANKLES)]


def test_planted_shift_undoes_the_slide_of_planted_feet_only():
    before, after = rest_frame(), rest_frame(root=(0.3, 1.0, -0.2))
    both = plausibility.planted_shift(ankles(before), ankles(after), before[219:], after[219:])
    np.testing.assert_allclose(both, [-0.3, 0.2], atol=1e-12)
    none = plausibility.planted_shift(ankles(before), ankles(after), before[219:], np.zeros(2))
    np.testing.assert_array_equal(none, [0.0, 0.0])
    # one planted foot: its own displacement is undone, whatever the other foot does
    bent = after.copy()
    bent[3 + 9 * 2:3 + 9 * 3] = skeleton.axis_angle_to_matrix(np.array([0.8, 0.0, 0.0])).ravel()  # right hip
    left = plausibility.planted_shift(ankles(before), ankles(bent), before[219:], np.array([1.0, 0.0]))
    np.testing.assert_allclose(left, -(ankles(bent)[0] - ankles(before)[0])[[0, 2]], atol=1e-12)


def test_floor_shift_puts_the_lowest_joint_on_the_floor():
    joints = motion.frames_to_joints(rest_frame(root=(0.0, 0.3, 0.0)))
    assert plausibility.floor_shift(joints, 0.1) == pytest.approx(0.1 - joints[:, 1].min())


def test_constrain_frames_grounds_and_plants_each_new_frame():
    previous = rest_frame()
    floor = motion.frames_to_joints(previous)[:, 1].min()
    # two new frames that slide 0.1 m along x each and sink by 0.2 m, feet planted throughout
    new = np.stack([rest_frame(root=(0.1, 0.8, 0.0)), rest_frame(root=(0.2, 0.6, 0.0))])
    out = np.asarray(constrain_frames(jnp.asarray(new[None]), jnp.asarray(previous[None]), jnp.asarray([floor]),
                                      ground=True, plant_feet=True))[0]
    np.testing.assert_allclose(out[:, :3], np.broadcast_to(previous[:3], (2, 3)), atol=1e-6)
    np.testing.assert_array_equal(out[:, 3:], new[:, 3:])  # poses and contacts untouched
    lifted = np.asarray(constrain_frames(jnp.asarray(new[None]), jnp.asarray(previous[None]), jnp.asarray([floor]),
                                         ground=True, plant_feet=False))[0]
    np.testing.assert_allclose(lifted[:, [0, 2]], new[:, [0, 2]], atol=1e-6)  # only the height changes
    np.testing.assert_allclose(lifted[:, 1], previous[1], atol=1e-6)
    unchanged = constrain_frames(jnp.asarray(new[None]), jnp.asarray(previous[None]), jnp.asarray([floor]),
                                 ground=False, plant_feet=False)
    np.testing.assert_array_equal(np.asarray(unchanged)[0], new)


def test_plant_floor_feet_stops_feet_on_the_floor_whatever_the_predicted_contacts():
    """A rest pose stands on both feet (the toes are the lowest joints); with contacts predicted
    0 a glide of 0.1 m per frame is undone by plant_floor_feet only; with one leg raised (its
    foot off the floor) the standing foot alone decides the shift."""
    joints = motion.frames_to_joints(rest_frame().astype(np.float64))
    np.testing.assert_array_equal(plausibility.feet_on_floor(joints), [1.0, 1.0])
    previous = rest_frame(contacts=(0.0, 0.0))
    floor = motion.frames_to_joints(previous)[:, 1].min()
    new = np.stack([rest_frame(root=(0.1, 1.0, 0.0), contacts=(0.0, 0.0)),
                    rest_frame(root=(0.2, 1.0, 0.1), contacts=(0.0, 0.0))])
    constrain = lambda frames, **flags: np.asarray(constrain_frames(
        jnp.asarray(frames[None]), jnp.asarray(previous[None]), jnp.asarray([floor]), ground=True, **flags))[0]
    np.testing.assert_allclose(constrain(new, plant_feet=True)[:, [0, 2]], new[:, [0, 2]], atol=1e-6)  # glides
    planted = constrain(new, plant_feet=False, plant_floor_feet=True)
    np.testing.assert_allclose(planted[:, :3], np.broadcast_to(previous[:3], (2, 3)), atol=1e-6)
    np.testing.assert_array_equal(planted[:, 3:], new[:, 3:])
    # the right hip bent forward 0.8 rad lifts the right foot: only the left one is on the floor
    raised = new.copy()
    raised[:, 3 + 9 * 2:3 + 9 * 3] = skeleton.axis_angle_to_matrix(np.array([-0.8, 0.0, 0.0])).ravel()
    raised_joints = motion.frames_to_joints(raised[0].astype(np.float64))
    np.testing.assert_array_equal(plausibility.feet_on_floor(raised_joints), [1.0, 0.0])
    out = constrain(raised, plant_feet=False, plant_floor_feet=True)
    left_toes = motion.frames_to_joints(out)[:, plausibility.FEET[0]]
    np.testing.assert_allclose(left_toes[1, [0, 2]], left_toes[0, [0, 2]], atol=1e-6)  # the standing foot stays


def test_upright_rotation_brings_a_lean_back_to_the_limit_about_the_pelvis():
    lean = rest_frame()
    lean[3:12] = skeleton.axis_angle_to_matrix(np.array([0.0, 0.0, np.radians(60.0)])).ravel()
    joints = motion.frames_to_joints(lean.astype(np.float64))
    torso = joints[plausibility.NECK] - joints[plausibility.PELVIS]
    before = np.degrees(np.arccos(torso[1] / np.linalg.norm(torso)))
    assert before > 55
    rotation = plausibility.upright_rotation(joints, 20.0)
    upright = (joints - joints[0]) @ rotation.T + joints[0]
    torso = upright[plausibility.NECK] - upright[plausibility.PELVIS]
    assert np.degrees(np.arccos(torso[1] / np.linalg.norm(torso))) == pytest.approx(20.0, abs=1e-6)
    np.testing.assert_allclose(plausibility.upright_rotation(motion.frames_to_joints(rest_frame()), 20.0),
                               np.eye(3), atol=1e-6)  # the rest pose leans less: untouched
    # in the rollout's correction: the orientation turns, the pelvis and the joint angles stay
    out = np.asarray(constrain_frames(jnp.asarray(lean[None, None]), jnp.asarray(rest_frame()[None]),
                                      jnp.zeros(1), ground=False, plant_feet=False, upright_deg=20.0))[0, 0]
    corrected = motion.frames_to_joints(out.astype(np.float64))
    np.testing.assert_allclose(corrected, upright, atol=1e-5)
    np.testing.assert_array_equal(out[12:], lean[12:])


def test_joint_limits_from_moments_and_rotations_turned_back_within_them():
    mean_frame = rest_frame().astype(np.float64)
    std = np.zeros(221)
    std[3 + 9 * 4:3 + 9 * 5] = 0.1  # the left knee varies: its spread is sqrt(9 * 0.01 / 2)
    means, limits = plausibility.joint_limits(mean_frame, std, sigmas=3.0, floor_rad=0.25)
    np.testing.assert_allclose(means, np.broadcast_to(np.eye(3), (24, 3, 3)), atol=1e-12)
    assert limits[0] == pytest.approx(np.pi)  # the global orientation is free
    assert limits[4] == pytest.approx(3.0 * np.sqrt(0.09 / 2.0))
    assert limits[5] == pytest.approx(0.25)  # a joint that never moves: the floor
    rotations = np.broadcast_to(np.eye(3), (24, 3, 3)).copy()
    axis = np.array([0.6, 0.0, 0.8])
    rotations[4] = skeleton.axis_angle_to_matrix(axis * 1.0)    # 1 rad: beyond the knee's 0.64 rad
    rotations[5] = skeleton.axis_angle_to_matrix(axis * 0.2)    # within the floor of 0.25 rad
    rotations[0] = skeleton.axis_angle_to_matrix(axis * 2.5)    # free
    limited = plausibility.limit_joint_rotations(rotations, means, limits)
    np.testing.assert_allclose(skeleton.matrix_to_axis_angle(limited[4]), axis * limits[4], atol=1e-9)
    np.testing.assert_allclose(limited[[0, 5]], rotations[[0, 5]], atol=1e-9)
    np.testing.assert_allclose(limited[6:], rotations[6:], atol=1e-9)
    # the share at or past a limit: the knee, 1 of the 23 limited joints, before and after limiting
    assert plausibility.share_at_limits(limited, means, limits) == pytest.approx(1 / 23)
    assert plausibility.share_at_limits(rotations, means, limits) == pytest.approx(1 / 23)
    rotations[5] = skeleton.axis_angle_to_matrix(axis * 0.26)  # just past its floor as well
    assert plausibility.share_at_limits(rotations[None].repeat(3, axis=0), means, limits) == pytest.approx(2 / 23)
    assert plausibility.share_at_limits(np.broadcast_to(np.eye(3), (24, 3, 3)), means, limits) == 0.0
