"""rd_jax's Python API on a tiny trained run: the layout of Dances (song-major, padded rows, seeds
first, joints = FK of the frames), one batched rollout against one rollout per song, songs given
as files or as features, seed clips as files or arrays, and evaluate on Dances = evaluate on the
same dances saved."""
import chex
import numpy as np
import pytest

import rd_jax
from rd_jax import motion
from rd_jax.data import aist
from rd_jax.errors import UserError
from rd_jax.evaluation import protocols


@pytest.fixture(scope="module")
def model(tiny_checkpoint):
    return rd_jax.load_model(tiny_checkpoint, "latest")


@pytest.fixture(scope="module")
def songs(aist_tree):
    """Two songs of different lengths: mBR0 cut to 70 frames (features without audio) and mPO1 (8 s, a file)."""
    full = rd_jax.music_features(aist_tree.music_dir / "mBR0.wav")
    short = full._replace(features=full.features[:70], onset_frames=full.onset_frames[full.onset_frames < 70],
                          beat_frames=full.beat_frames[full.beat_frames < 70], path=None)
    return short, aist_tree.music_dir / "mPO1.wav"


@pytest.fixture(scope="module")
def dances(model, songs):
    return rd_jax.generate(model, list(songs), samples=2, progress=False)


def test_dances_are_song_major_padded_and_start_with_the_stored_seeds(model, songs, dances):
    assert dances.names == ("mBR0_sample0", "mBR0_sample1", "mPO1_sample0", "mPO1_sample1")
    assert dances.songs == ("mBR0", "mBR0", "mPO1", "mPO1") and dances.styles == ("BR", "BR", "PO", "PO")
    np.testing.assert_array_equal(dances.lengths, [70, 70, 160, 160])
    chex.assert_shape([dances.frames, dances.contacts, dances.joints], [(4, 160, 219), (4, 160, 2), (4, 160, 24, 3)])
    assert not dances.frames[:2, 70:].any() and not dances.joints[:2, 70:].any()
    assert dances.music == (None, None, songs[1], songs[1])
    stored_seeds, _ = model.style_seeds.for_genre("PO")
    np.testing.assert_array_equal(dances.frames[2:, :40], stored_seeds[:2, :, :motion.POSE_DIM])
    for frames, joints, length in zip(dances.frames, dances.joints, dances.lengths):
        rigid = motion.rigid_frames(frames[:length].astype(np.float64))
        np.testing.assert_allclose(joints[:length], motion.frames_to_joints(rigid), atol=1e-5)
        assert np.abs(np.diff(frames[40:length], axis=0)).max() > 0


def test_one_batch_agrees_with_one_rollout_per_song(model, songs, dances):
    apart = [rd_jax.generate(model, song, samples=2, progress=False) for song in songs]
    per_song = rd_jax.generate(model, list(songs), samples=2, per_song_batches=True, progress=False)
    for index, alone in enumerate(apart):
        rows = slice(2 * index, 2 * index + 2)
        length = alone.lengths[0]
        np.testing.assert_array_equal(per_song.frames[rows, :length], alone.frames[:, :length])
        # another batch: the same dance to float rounding (amplified a little over 120 steps)
        np.testing.assert_allclose(dances.frames[rows, :length], alone.frames[:, :length], atol=1e-3)


def test_a_song_as_a_file_or_as_its_features_and_a_seed_as_a_file_or_an_array(model, songs, aist_tree, tmp_path):
    song = songs[1]
    from_file = rd_jax.generate(model, song, seconds=2.5, progress=False)
    from_features = rd_jax.generate(model, rd_jax.music_features(song), seconds=2.5, progress=False)
    np.testing.assert_array_equal(from_file.frames, from_features.frames)
    clip = aist.motion_pkl_to_frames(aist_tree.motion_path(aist_tree.splits["train"][0]))
    np.save(tmp_path / "seed.npy", clip)
    seeded = [rd_jax.generate(model, song, seconds=2.5, seed_motion=seed, progress=False)
              for seed in (tmp_path / "seed.npy", clip)]
    np.testing.assert_array_equal(seeded[0].frames, seeded[1].frames)
    assert seeded[0].styles == (None,)  # without a style the seed clip is its own exemplar
    with pytest.raises(UserError, match="seed_motion: expected 20 fps frame vectors"):
        rd_jax.generate(model, song, seed_motion=clip[:, :100], progress=False)


def test_evaluate_scores_dances_as_it_scores_their_saved_joints(dances, aist_tree, tmp_path):
    rd_jax.save(dances, tmp_path / "saved", formats=["joints"], progress=False)
    options = dict(protocol=protocols.get_protocol("robustdancer"), gt_split="test", music_dir=aist_tree.music_dir,
                   style=True, cache=False, progress=False)
    in_memory = rd_jax.evaluate(dances, aist_tree.aist_dir, **options)
    saved = rd_jax.evaluate(tmp_path / "saved", aist_tree.aist_dir, joints_fps=20, **options)
    assert in_memory["counts"] == saved["counts"] == {"generated": 4, "ground_truth": 3, "beat_scored": 4}
    for key in ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S"):
        assert in_memory[key] == saved[key], key
