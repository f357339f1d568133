"""Seed motion loading (npy / pkl / bvh), seed windows and music looping for `generate`."""
import re

import chex
import numpy as np
import pytest

from rd_jax import motion, skeleton
from rd_jax.api import load_seed_motion
from rd_jax.errors import UserError
from rd_jax.data import aist, labels, music
from rd_jax.data.preprocess import compute_sequence
from rd_jax.export import write_bvh
from rd_jax.generation import inputs

import slow_references
from aist_fixture import beat_stopping_motion


@pytest.fixture(scope="module")
def seed_pkl(tmp_path_factory):
    """A 5 s AIST++-style motion at 60 fps (300 frames), scaling 90."""
    poses, trans = beat_stopping_motion(np.random.default_rng(3), 300, bpm=100.0)
    path = tmp_path_factory.mktemp("seed") / "gBR_sBM_cAll_d01_mBR0_ch01.pkl"
    aist.write_motion_pkl(path, poses, trans, smpl_scaling=90.0)
    return path


def test_pkl_seed_equals_the_training_cache_frames(seed_pkl, tmp_path):
    frames = load_seed_motion(seed_pkl)
    chex.assert_shape(frames, (100, motion.FRAME_DIM))
    chex.assert_type(frames, np.float32)
    compute_sequence(seed_pkl, tmp_path / "cached.npz", labels.CONTACT_THRESHOLD_M_S)
    cached = np.load(tmp_path / "cached.npz")["frames"]
    np.testing.assert_allclose(frames[:, :motion.POSE_DIM], cached[:, :motion.POSE_DIM], atol=1e-5)
    np.testing.assert_array_equal(frames[:, motion.CONTACTS], cached[:, motion.CONTACTS])
    assert 0 < frames[:, motion.CONTACTS].mean() < 1  # the clip both plants and lifts its feet


def test_npy_seed_keeps_the_pose_and_labels_contacts_at_20fps(seed_pkl, tmp_path):
    pose = aist.motion_pkl_to_frames(seed_pkl)
    path = tmp_path / "seed.npy"
    np.save(path, pose)
    frames = load_seed_motion(path)
    chex.assert_shape(frames, (len(pose), motion.FRAME_DIM))
    np.testing.assert_allclose(frames[:, :motion.POSE_DIM], pose, atol=1e-5)
    expected, _ = labels.sequence_labels(motion.frames_to_joints(pose.astype(np.float64)), 20.0)
    np.testing.assert_array_equal(frames[:, motion.CONTACTS], expected)


def test_npy_seed_with_contacts_has_them_recomputed(seed_pkl, tmp_path):
    pose = aist.motion_pkl_to_frames(seed_pkl)
    np.save(tmp_path / "pose.npy", pose)
    np.save(tmp_path / "full.npy", np.concatenate([pose, np.full((len(pose), 2), 7.0, np.float32)], axis=1))
    np.testing.assert_array_equal(load_seed_motion(tmp_path / "full.npy"),
                                  load_seed_motion(tmp_path / "pose.npy"))


def test_bvh_seed_at_60fps_matches_the_pkl(seed_pkl, tmp_path):
    smpl = aist.read_smpl_motion(seed_pkl)
    write_bvh(tmp_path / "seed.bvh", aist.smpl_to_frames(smpl.poses, smpl.translation), fps=60)
    from_bvh = load_seed_motion(tmp_path / "seed.bvh")
    from_pkl = load_seed_motion(seed_pkl)
    chex.assert_equal_shape([from_bvh, from_pkl])
    np.testing.assert_allclose(from_bvh[:, :motion.POSE_DIM], from_pkl[:, :motion.POSE_DIM], atol=1e-4)
    np.testing.assert_array_equal(from_bvh[:, motion.CONTACTS], from_pkl[:, motion.CONTACTS])


def test_bvh_seed_at_30fps_is_interpolated_to_20fps(seed_pkl, tmp_path):
    pose30 = aist.motion_pkl_to_frames(seed_pkl)  # 100 frames, written as if 30 fps
    write_bvh(tmp_path / "seed30.bvh", pose30, fps=30)
    frames = load_seed_motion(tmp_path / "seed30.bvh")
    chex.assert_shape(frames, (67, motion.FRAME_DIM))  # floor(99 * 20 / 30) + 1
    # 20 fps frame 2k is 30 fps frame 3k exactly; odd frames lie halfway between two frames
    np.testing.assert_allclose(frames[::2, :motion.POSE_DIM], pose30[::3], atol=1e-4)
    root, rotations, _ = motion.unpack_frames(frames[1:2].astype(np.float64))
    halfway = 0.5 * (pose30[1] + pose30[2]).astype(np.float64)
    np.testing.assert_allclose(root[0], halfway[motion.ROOT], atol=1e-4)
    expected = skeleton.orthonormalize(halfway[motion.ROTATIONS].reshape(24, 3, 3))
    np.testing.assert_allclose(rotations[0], expected, atol=1e-4)


def test_seed_windows_are_evenly_spaced():
    clip = np.arange(100, dtype=np.float32)[:, None] * np.ones((1, 3), np.float32)
    windows = inputs.seed_windows(clip, 3, window=40)
    chex.assert_shape(windows, (3, 40, 3))
    np.testing.assert_array_equal(windows[:, 0, 0], [0, 30, 60])
    np.testing.assert_array_equal(windows[2, :, 0], np.arange(60, 100))
    np.testing.assert_array_equal(inputs.seed_windows(clip[:40], 2, window=40)[:, 0, 0], [0, 0])


def _stored_seeds():
    """Stored style seeds of two styles whose every frame value names it: seeds 100 + i, exemplars
    200 + i, the first channel of frame t of clip i also + t / 1000."""
    from rd_jax.data.seeds import StyleSeeds
    count, window = 5, 40
    ramp = np.arange(window, dtype=np.float32)[None, :, None] / 1000
    clips = np.arange(count, dtype=np.float32)[:, None, None] + ramp + np.zeros((1, 1, motion.FRAME_DIM), np.float32)
    genre = np.array(["HO", "HO", "HO", "BR", "BR"])
    names = np.array([f"d{i}" for i in range(count)])
    return StyleSeeds(100 + clips, 200 + clips, genre, names, np.zeros(count, np.int64), names[::-1],
                      np.full(count, 7, np.int64), 0.7)


def test_style_dance_exemplars_are_the_stored_exemplars_of_the_style():
    """motion_exemplar="style_dance" (the bundled model's, and the default of a stored config
    without the field): a stored seed takes its own stored exemplar, a seed clip of the caller's
    the style's stored exemplar i (mod K), a seed clip without a style is its own exemplar."""
    stored = _stored_seeds()
    seed, exemplar = inputs.seeds_and_exemplars("HO", 4, None, stored, 40, "style_dance")
    np.testing.assert_array_equal(seed[:, 0, 0], [100, 101, 102, 100])
    np.testing.assert_array_equal(exemplar[:, 0, 0], [200, 201, 202, 200])
    np.testing.assert_array_equal(exemplar, stored.exemplar_frames[[0, 1, 2, 0]])
    seed, exemplar = inputs.seeds_and_exemplars("BR", 3, None, stored, 40, "style_dance")
    np.testing.assert_array_equal(exemplar, stored.exemplar_frames[[3, 4, 3]])
    # today's default is this choice
    default = inputs.seeds_and_exemplars("BR", 3, None, stored, 40)
    np.testing.assert_array_equal(default[1], exemplar)
    clip = np.random.default_rng(0).normal(size=(100, motion.FRAME_DIM)).astype(np.float32)
    seed, exemplar = inputs.seeds_and_exemplars("BR", 3, clip, stored, 40, "style_dance")
    np.testing.assert_array_equal(seed, np.stack([clip[0:40], clip[30:70], clip[60:100]]))
    np.testing.assert_array_equal(exemplar, stored.exemplar_frames[[3, 4, 3]])
    seed, exemplar = inputs.seeds_and_exemplars(None, 2, clip, None, 40, "style_dance")
    np.testing.assert_array_equal(exemplar, seed)
    np.testing.assert_array_equal(seed[1], clip[60:])


def test_seed_exemplars_are_the_seeds_themselves():
    """motion_exemplar="seed" (the paper's "fixed seed motion as the motion style exemplar"):
    each dance's exemplar is its own seed window, stored or the caller's, frame for frame."""
    stored = _stored_seeds()
    seed, exemplar = inputs.seeds_and_exemplars("HO", 4, None, stored, 40, "seed")
    np.testing.assert_array_equal(seed, stored.seed_frames[[0, 1, 2, 0]])
    np.testing.assert_array_equal(exemplar, stored.seed_frames[[0, 1, 2, 0]])
    assert exemplar.max() < 150  # no stored exemplar (values 200 + ...) among them
    clip = np.random.default_rng(1).normal(size=(70, motion.FRAME_DIM)).astype(np.float32)
    for style in ("BR", None):
        seed, exemplar = inputs.seeds_and_exemplars(style, 2, clip, stored, 40, "seed")
        np.testing.assert_array_equal(seed, np.stack([clip[0:40], clip[30:70]]))
        np.testing.assert_array_equal(exemplar, seed)
    with pytest.raises(ValueError, match="motion_exemplar must be one of"):
        inputs.seeds_and_exemplars("HO", 1, None, stored, 40, "middle")


@pytest.mark.parametrize("case, message", [
    ("short_npy", "39 frames at 20 fps"),
    ("short_pkl", r"34 frames at 20 fps \(100 at 60 fps\); at least 40"),
    ("nan", "NaN/inf"),
    ("joints", "expected 20 fps frame vectors"),
    ("not_rotations", "not rotation matrices"),
    ("missing", "not found"),
    ("text", "unsupported seed motion file"),
])
def test_bad_seed_motion_is_a_user_error_naming_the_file(seed_pkl, tmp_path, case, message):
    pose = aist.motion_pkl_to_frames(seed_pkl)
    path = tmp_path / f"{case}.npy"
    if case == "short_npy":
        np.save(path, pose[:39])
    elif case == "short_pkl":
        path = tmp_path / "short.pkl"
        smpl = aist.read_smpl_motion(seed_pkl)
        aist.write_motion_pkl(path, smpl.poses[:100], smpl.translation[:100])
    elif case == "nan":
        pose[5, 10] = np.nan
        np.save(path, pose)
    elif case == "joints":
        np.save(path, motion.frames_to_joints(pose))
    elif case == "not_rotations":
        np.save(path, np.random.default_rng(0).normal(size=pose.shape).astype(np.float32))
    elif case == "text":
        path = tmp_path / "seed.txt"
        path.write_text("hello")
    with pytest.raises(UserError, match=message) as error:
        load_seed_motion(path)
    assert str(path) in str(error.value)


@pytest.mark.parametrize("kind, frames, message", [
    ("pkl", 1, r"seed motion has 1 frame at 20 fps \(1 at 60 fps\); at least 40 are needed"),
    ("pkl", 2, r"seed motion has 1 frame at 20 fps \(2 at 60 fps\); at least 40 are needed"),
    ("bvh", 1, r"seed motion has 1 frame at 20 fps \(1 at 30 fps\); at least 40 are needed"),
    ("npy", 1, r"seed motion has 1 frame at 20 fps; at least 40 are needed"),
])
def test_a_seed_of_a_frame_or_two_is_refused_before_its_foot_contacts_are_labelled(
        seed_pkl, tmp_path, kind, frames, message):
    """Labelling takes velocities (np.gradient needs two frames): the length is checked first."""
    smpl = aist.read_smpl_motion(seed_pkl)
    path = tmp_path / f"seed.{kind}"
    if kind == "pkl":
        aist.write_motion_pkl(path, smpl.poses[:frames], smpl.translation[:frames])
    elif kind == "bvh":  # 30 fps: interpolated to 20 fps, then labelled there
        write_bvh(path, aist.smpl_to_frames(smpl.poses[:frames], smpl.translation[:frames]), fps=30)
    else:
        np.save(path, aist.smpl_to_frames(smpl.poses[:frames], smpl.translation[:frames]))
    with pytest.raises(UserError, match=f"{re.escape(str(path))}: {message}$"):
        load_seed_motion(path)


def test_loop_music_repeats_features_and_beats_across_the_loop_point():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(50, 32)).astype(np.float32)
    onsets, beats = np.array([3, 20, 45]), np.array([10, 30])
    analysis = music.MusicAnalysis(features, onsets, beats, np.zeros(50, np.int32), 2.5)
    looped = inputs.loop_music(analysis, 137, "onset", beat_cap=40)
    chex.assert_shape(looped.features, (137, 32))
    np.testing.assert_array_equal(looped.features[100:137], features[:37])
    events = [e + 50 * k for k in range(3) for e in onsets]
    np.testing.assert_array_equal(looped.frames_to_next_beat, slow_references.frames_to_next_beat(events, 137, 40))
    assert looped.frames_to_next_beat[46] == 7  # from 46 the next onset is 50 + 3
    short = inputs.loop_music(analysis, 37, "beat_track", beat_cap=5)
    chex.assert_shape(short.features, (37, 32))
    np.testing.assert_array_equal(short.features, features[:37])
    np.testing.assert_array_equal(short.frames_to_next_beat, slow_references.frames_to_next_beat([10, 30], 37, 5))
