"""Per-frame labels: mirroring, foot contacts, motion beats and their pooling to 20 fps."""
import chex
import numpy as np
import pytest

from rd_jax import motion, skeleton
from rd_jax.data import labels
import slow_references


def random_frames(rng, shape, with_contacts=True):
    aa = rng.normal(0, 0.8, size=shape + (24, 3))
    rot = skeleton.axis_angle_to_matrix(aa)
    root = rng.normal(size=shape + (3,))
    contacts = rng.integers(0, 2, size=shape + (2,)).astype(np.float64) if with_contacts else None
    return motion.pack_frames(root, rot, contacts)


@pytest.mark.parametrize("with_contacts", [True, False])
def test_mirroring_twice_is_identity(with_contacts):
    frames = random_frames(np.random.default_rng(0), (3, 11), with_contacts).astype(np.float32)
    mirrored = labels.mirror_frames(frames)
    chex.assert_equal_shape([mirrored, frames])
    chex.assert_type(mirrored, np.float32)
    assert np.abs(mirrored - frames).max() > 0.1
    np.testing.assert_allclose(labels.mirror_frames(mirrored), frames, atol=1e-6)


def test_mirror_matches_slow_reference():
    frames = random_frames(np.random.default_rng(1), (5,))
    fast = labels.mirror_frames(frames)
    reflect = np.diag([-1.0, 1.0, 1.0])
    root, rot, contacts = motion.unpack_frames(frames)
    for t in range(5):
        slow_rot = np.stack([reflect @ rot[t, skeleton.MIRROR_PERMUTATION[j]] @ reflect for j in range(24)])
        slow = np.concatenate([reflect @ root[t], slow_rot.reshape(-1), contacts[t, ::-1]])
        np.testing.assert_allclose(fast[t], slow, atol=1e-12)


def symmetric_skeleton(monkeypatch):
    """Make the rest skeleton exactly left/right symmetric so reflection commutes with FK."""
    offsets = skeleton.SMPL_OFFSETS.copy()
    for left, right in skeleton.MIRROR_PAIRS:
        mean = (offsets[left] * [-1, 1, 1] + offsets[right]) / 2
        offsets[right], offsets[left] = mean, mean * [-1, 1, 1]
    for joint in range(24):
        if joint not in skeleton.MIRROR_PERMUTATION[skeleton.MIRROR_PERMUTATION != np.arange(24)]:
            offsets[joint, 0] = 0.0
    monkeypatch.setattr(skeleton, "SMPL_OFFSETS", offsets)
    monkeypatch.setattr(skeleton, "SMPL_J0", skeleton.SMPL_J0 * [0, 1, 1])


def test_mirrored_fk_equals_reflected_fk(monkeypatch):
    frames = random_frames(np.random.default_rng(2), (20,))
    # on the real (slightly asymmetric) SMPL skeleton the two agree to within a few cm
    gap = np.abs(motion.frames_to_joints(labels.mirror_frames(frames))
                 - slow_references.mirror_joints(motion.frames_to_joints(frames))).max()
    assert gap < 0.06
    symmetric_skeleton(monkeypatch)
    mirrored_fk = motion.frames_to_joints(labels.mirror_frames(frames))
    reflected_fk = slow_references.mirror_joints(motion.frames_to_joints(frames))
    chex.assert_shape(mirrored_fk, (20, 24, 3))
    np.testing.assert_allclose(mirrored_fk, reflected_fk, atol=1e-9)


def stopping_motion(stop_frames, num_frames, rng):
    """Joint positions (T, 24, 3) that ease (cosine) from one random pose to the next between stops.

    Each move's length grows with the square of its duration, so every joint decelerates
    into a stop exactly as fast as it accelerates out of it: the stop frame is then the
    unambiguous speed minimum even at frame resolution.
    """
    keys = np.concatenate([[0], stop_frames, [num_frames - 1]])
    durations = np.diff(keys) / 60.0
    directions = rng.normal(size=(len(durations), 24, 3))
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    steps = directions * (durations ** 2)[:, None, None]
    key_pos = np.concatenate([np.zeros((1, 24, 3)), np.cumsum(steps, axis=0)])
    t = np.arange(num_frames)
    seg = np.clip(np.searchsorted(keys, t, side="right") - 1, 0, len(keys) - 2)
    phase = (t - keys[seg]) / (keys[seg + 1] - keys[seg])
    ease = (0.5 - 0.5 * np.cos(np.pi * phase))[:, None, None]
    return key_pos[seg] * (1 - ease) + key_pos[seg + 1] * ease


def test_beats_land_on_the_frames_where_motion_stops():
    rng = np.random.default_rng(3)
    stops = np.array([31, 70, 101, 160, 237, 262])
    joints = stopping_motion(stops, 300, rng)
    beats = labels.motion_beats(joints, fps=60)
    chex.assert_shape(beats, (300,))
    np.testing.assert_array_equal(np.flatnonzero(beats), stops)


def test_no_beats_without_deceleration():
    still = np.zeros((100, 24, 3))
    assert not labels.motion_beats(still).any()
    drifting = np.linspace(0, 2, 100)[:, None, None] * np.ones((1, 24, 3))
    assert not labels.motion_beats(drifting).any()
    rng = np.random.default_rng(4)
    jitter = rng.normal(size=(100, 24, 3)) * 1e-5  # sensor noise only: minima too weak
    assert not labels.motion_beats(jitter).any()


def test_pooling_is_or_over_groups_of_three_and_keeps_every_beat():
    rng = np.random.default_rng(5)
    for length in (30, 31, 32):
        beats60 = rng.random(length) < 0.15
        pooled = labels.pool_labels(beats60)
        chex.assert_shape(pooled, (-(-length // 3),))
        slow = np.array([beats60[3 * i:3 * i + 3].any() for i in range(-(-length // 3))])
        np.testing.assert_array_equal(pooled, slow)
        assert pooled[np.flatnonzero(beats60) // 3].all()
    contacts = rng.random((10, 2)) < 0.5
    chex.assert_shape(labels.pool_labels(contacts), (4, 2))


def test_pooled_beats_of_stopping_motion():
    joints = stopping_motion(np.array([31, 70, 101, 160]), 200, np.random.default_rng(6))
    contacts, beats = labels.sequence_labels(joints, fps=60)
    chex.assert_shape([contacts, beats], [(67, 2), (67,)])
    np.testing.assert_array_equal(np.flatnonzero(beats), [10, 23, 33, 53])


def test_contacts_follow_the_speed_threshold():
    num_frames, fps = 60, 60
    joints = np.zeros((num_frames, 24, 3))
    # left ankle still, right ankle at 0.5 m/s for the first half then 0.7 m/s
    speed = np.where(np.arange(num_frames) < 30, 0.5, 0.7)
    joints[:, labels.RIGHT_ANKLE, 0] = np.cumsum(speed) / fps
    contacts = labels.foot_contacts(joints, fps=fps, threshold_m_s=0.6)
    chex.assert_shape(contacts, (num_frames, 2))
    assert contacts[:, 0].all()
    assert contacts[:24, 1].all() and not contacts[36:, 1].any()
    assert not labels.foot_contacts(joints, fps=fps, threshold_m_s=0.4)[:, 1].any()
    # clips shorter than the smoothing window still work
    chex.assert_shape(labels.foot_contacts(joints[:4]), (4, 2))


def test_a_single_frame_is_labelled_without_contacts_or_beats():
    """A one-frame AIST++ file has no speed to measure (np.gradient needs two frames): preprocess
    keeps it, flagged too short, instead of failing on it."""
    contacts, beats = labels.sequence_labels(np.zeros((1, 24, 3)), fps=60)
    chex.assert_shape([contacts, beats], [(1, 2), (1,)])
    assert not contacts.any() and not beats.any()
