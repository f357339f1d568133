"""SynthDance move primitives: easing, beat-keyed interpolation, joint limits, the body on the floor."""
import itertools

import chex
import numpy as np
import pytest

import slow_references
from rd_jax import skeleton
from rd_jax.synthdance import moves
from rd_jax.synthdance.styles import STYLES


def test_joint_limits_are_mirror_symmetric_and_ordered():
    limits = moves.JOINT_LIMITS
    chex.assert_shape(limits, (24, 2, 3))
    assert np.all(limits[:, 0] <= limits[:, 1])
    for joint in range(24):
        mirror = skeleton.MIRROR_PERMUTATION[joint]
        # mirroring (x, y, z) -> (x, -y, -z) maps the allowed box of a joint onto its mirror's
        np.testing.assert_allclose(limits[mirror, 0], np.minimum(limits[joint, 0] * moves.MIRROR_SIGN,
                                                                 limits[joint, 1] * moves.MIRROR_SIGN))
    wild = np.random.default_rng(0).normal(0, 3, (5, 24, 3))
    clipped = moves.clip_to_joint_limits(wild)
    assert slow_references.within_joint_limits(clipped) and not slow_references.within_joint_limits(wild)


@pytest.mark.parametrize("power", [1.6, 2.0, 3.5])
def test_ease_goes_from_0_to_1_monotonically_with_flat_ends(power):
    s = np.linspace(0, 1, 1001)
    e = moves.ease(s, power)
    assert e[0] == 0 and e[-1] == 1
    assert np.all(np.diff(e) >= 0)
    np.testing.assert_allclose(e + e[::-1], 1.0, atol=1e-12)  # symmetric about s = 1/2
    h = 1e-4
    assert moves.ease(np.array([h]), power)[0] / h < 0.05           # slope ~0 at the start
    assert (1 - moves.ease(np.array([1 - h]), power)[0]) / h < 0.05  # ... and at the end


def test_interpolate_keys_matches_slow_reference_and_stops_on_keys():
    rng = np.random.default_rng(1)
    key_times = np.cumsum(rng.uniform(0.3, 0.7, 6))
    key_values = rng.normal(size=(6, 4, 3))
    times = np.linspace(key_times[0] - 0.2, key_times[-1] + 0.2, 301)
    got = moves.interpolate_keys(key_times, key_values, times, power=2.5)
    chex.assert_shape(got, (301, 4, 3))
    for n, t in enumerate(times):
        if t <= key_times[0]:
            expected = key_values[0]
        elif t >= key_times[-1]:
            expected = key_values[-1]
        else:
            k = max(i for i in range(len(key_times)) if key_times[i] <= t)
            s = (t - key_times[k]) / (key_times[k + 1] - key_times[k])
            w = s ** 2.5 / (s ** 2.5 + (1 - s) ** 2.5)
            expected = (1 - w) * key_values[k] + w * key_values[k + 1]
        np.testing.assert_allclose(got[n], expected, atol=1e-12)
    # exactly the key values on the beats, and (nearly) at rest there
    np.testing.assert_allclose(moves.interpolate_keys(key_times, key_values, key_times, 2.5), key_values, atol=1e-12)
    h = 1e-3
    around = moves.interpolate_keys(key_times, key_values, np.concatenate([key_times[1:-1] - h, key_times[1:-1] + h]), 2.5)
    velocity = (around[len(key_times) - 2:] - around[:len(key_times) - 2]) / (2 * h)
    assert np.abs(velocity).max() < 0.05


@pytest.mark.parametrize("elevation,forward", [(0.3, 0.0), (np.pi / 2, 0.0), (np.pi / 2, np.pi / 2),
                                               (2.5, 0.4), (1.0, -0.8)])
def test_upper_arm_axis_angle_points_both_arms_where_asked(elevation, forward):
    aa = np.zeros((24, 3))
    left = moves.upper_arm_axis_angle(elevation, forward)
    aa[moves.LSHOULDER] = left
    aa[skeleton.MIRROR_PERMUTATION[moves.LSHOULDER]] = left * moves.MIRROR_SIGN
    joints = skeleton.smpl_poses_to_joints(aa.reshape(72), np.zeros(3))
    target = np.array([np.sin(elevation) * np.cos(forward), -np.cos(elevation), np.sin(elevation) * np.sin(forward)])
    rest = skeleton.rest_joint_positions()
    for shoulder, elbow, sign in ((16, 18, 1.0), (17, 19, -1.0)):
        # the rest bone runs along +-x (to within a few degrees): it ends up along the target,
        # mirrored in x for the right arm
        rest_bone = rest[elbow] - rest[shoulder]
        bone = joints[elbow] - joints[shoulder]
        rest_angle = np.arccos(abs(rest_bone[0]) / np.linalg.norm(rest_bone))
        mirrored_target = target * np.array([sign, 1, 1])
        angle = np.arccos(np.clip(bone @ mirrored_target / np.linalg.norm(bone), -1, 1))
        assert angle <= rest_angle + 1e-9
        rotation = skeleton.axis_angle_to_matrix(aa[shoulder])
        np.testing.assert_allclose(rotation @ np.array([sign, 0, 0]), mirrored_target, atol=1e-9)


def test_every_style_move_combination_stays_within_joint_limits():
    rng = np.random.default_rng(2)
    for style in STYLES.values():
        for combination in itertools.product(*(style.vocabulary[part] for part in moves.BODY_PARTS)):
            choice = dict(zip(moves.BODY_PARTS, combination))
            amounts = {part: style.amount_range[1] * 1.15 for part in moves.BODY_PARTS}
            keys = moves.compose_phrase(style.stance, choice, amounts, rng)
            chex.assert_shape([keys.poses, keys.yaw, keys.travel], [(8, 24, 3), (9,), (9, 2)])
            assert slow_references.within_joint_limits(keys.poses), (style.code, choice)
            # the phrase hands on whole turns and no net travel, so its repeats line up
            assert abs(np.sin(keys.yaw[-1] / 2)) < 1e-9 and np.allclose(keys.travel[-1], 0)
            # something moves between every pair of consecutive beats: each beat is an accent
            change = np.abs(np.diff(np.concatenate([keys.poses, keys.poses[:1]]), axis=0)).sum(axis=(1, 2))
            assert change.min() > 0.05, (style.code, choice, change)


def test_render_dance_stands_on_the_floor_and_rests_on_beats():
    rng = np.random.default_rng(3)
    style = STYLES["BR"]
    keys = moves.compose_phrase(style.stance, {"legs": "lunge", "arms": "punch", "torso": "twist",
                                               "root": "quarter_turns"}, dict.fromkeys(moves.BODY_PARTS, 1.0), rng)
    period = 0.5
    key_times = period * np.arange(-1, 10)
    poses = keys.poses[np.arange(-1, 10) % 8]
    smpl_poses, translation = moves.render_dance(key_times, poses, keys.yaw[np.arange(-1, 10) % 8],
                                                 keys.travel[np.arange(-1, 10) % 8], 240, 60.0, 2.2)
    chex.assert_shape([smpl_poses, translation], [(240, 72), (240, 3)])
    chex.assert_type([smpl_poses, translation], [np.float32, np.float32])
    joints = skeleton.smpl_poses_to_joints(smpl_poses.astype(np.float64), translation.astype(np.float64))
    np.testing.assert_allclose(joints[:, moves.FOOT_JOINTS, 1].min(axis=1), 0.0, atol=1e-5)
    speed = np.linalg.norm(np.gradient(joints, axis=0), axis=-1).sum(axis=1) * 60
    beat_frames = (key_times[1:9] * 60).astype(int)
    mid_frames = beat_frames[:-1] + 15
    assert speed[beat_frames[1:]].max() < 0.05 * speed[mid_frames].min()
    # the root orientation is yaw applied on top of the keyed pelvis tilt
    frame = beat_frames[2]
    expected = moves.yaw_matrix(np.array(keys.yaw[2])) @ skeleton.axis_angle_to_matrix(keys.poses[2, 0])
    np.testing.assert_allclose(skeleton.axis_angle_to_matrix(smpl_poses[frame, :3].astype(np.float64)), expected, atol=1e-5)


def test_turns_pivot_on_the_supporting_foot_instead_of_sliding_it():
    rng = np.random.default_rng(4)
    style = STYLES["JB"]
    keys = moves.compose_phrase(style.stance, {"legs": "plie", "arms": "reach", "torso": "twist",
                                               "root": "spin"}, dict.fromkeys(moves.BODY_PARTS, 1.0), rng)
    beats = np.arange(-1, 17)
    key_times = 0.5 * beats
    yaw = keys.yaw[beats % 8] + keys.yaw[-1] * (beats // 8)  # one full turn per phrase
    smpl_poses, translation = moves.render_dance(key_times, keys.poses[beats % 8], yaw,
                                                 np.zeros((len(beats), 2)), 480, 60.0, 1.6)
    joints = skeleton.smpl_poses_to_joints(smpl_poses.astype(np.float64), translation.astype(np.float64))
    planted = slow_references.planted_foot_speeds(joints)
    assert len(planted) > 200
    # the reference without pinning: the same body turning about a fixed pelvis position
    fixed_root = translation.astype(np.float64).copy()
    fixed_root[:, [0, 2]] = 0.0
    sliding = slow_references.planted_foot_speeds(skeleton.smpl_poses_to_joints(smpl_poses.astype(np.float64), fixed_root))
    assert np.median(planted) < 0.02 and np.percentile(planted, 90) < 0.25
    assert np.percentile(sliding, 90) > 4 * np.percentile(planted, 90)
