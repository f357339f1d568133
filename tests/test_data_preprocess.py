"""preprocess end to end on the fixture tree: contents, resumability, workers, bad input."""
import json
import pickle
import shutil

import chex
import numpy as np
import pytest

from rd_jax import cli, skeleton
from rd_jax.data import aist, cache, labels, music
from rd_jax.data.aist import DataError
from rd_jax.data.preprocess import preprocess


def test_index_lists_splits_genres_lengths_and_flags(aist_tree, aist_cache):
    index = json.loads((aist_cache / "index.json").read_text())
    names = {entry["name"]: entry for entry in index["sequences"]}
    everything = {n for names_ in aist_tree.splits.values() for n in names_}
    assert set(names) == everything - set(aist_tree.ignored)
    assert index["ignored"] == list(aist_tree.ignored)
    for split, split_names in aist_tree.splits.items():
        for name in set(split_names) - set(aist_tree.ignored):
            assert names[name]["split"] == split
            n60 = len(aist.load_motion_pkl(aist_tree.motion_path(name))["smpl_poses"])
            assert names[name]["num_frames"] == -(-n60 // 3)
            assert names[name]["too_short"] == (name in aist_tree.short)
    assert names["gHO_sBM_cAll_d13_mHO4_ch01"]["genre_index"] == 5
    assert sorted(m["music_id"] for m in index["music"]) == sorted(aist_tree.music_ids)
    assert not list(aist_cache.rglob("*.tmp"))


def test_cached_arrays_match_the_pipeline(aist_tree, aist_cache):
    dataset = cache.load_cache(aist_cache)
    record = next(r for r in dataset.sequences if r.name == "gPO_sBM_cAll_d07_mPO0_ch01")
    smpl = aist.read_smpl_motion(aist_tree.motion_path(record.name))
    chex.assert_shape(record.frames, (-(-len(smpl.poses) // 3), 221))
    chex.assert_type([record.frames, record.frames_to_next_beat], [np.float32, np.int32])
    np.testing.assert_allclose(record.frames[:, :219],
                               aist.motion_pkl_to_frames(aist_tree.motion_path(record.name)), atol=1e-6)
    joints = skeleton.smpl_poses_to_joints(smpl.poses.astype(np.float64), smpl.translation.astype(np.float64))
    contacts, beats = labels.sequence_labels(joints)
    np.testing.assert_array_equal(record.frames[:, 219:], contacts.astype(np.float32))
    np.testing.assert_array_equal(record.motion_beats, beats)
    # the fixture dance stops on every beat of its 80 BPM music: 45 source frames apart
    expected = np.arange(45, len(smpl.poses) - 1, 45) // 3
    np.testing.assert_array_equal(np.flatnonzero(record.motion_beats), expected)
    np.testing.assert_array_equal(record.frames_to_next_beat,
                                  music.frames_to_next_beat(expected, len(record.frames), 40))
    piece = dataset.music["mPO0"]
    analysis = music.analyze_music(aist_tree.music_dir / "mPO0.wav")
    np.testing.assert_allclose(piece.features, analysis.features, atol=1e-5)
    np.testing.assert_array_equal(piece.frames_to_next_beat, analysis.frames_to_next_beat)
    np.testing.assert_array_equal(piece.beat_frames, analysis.beat_frames)
    assert piece.genre_index == 1 and piece.duration_s == pytest.approx(8.0, abs=1e-3)


def test_statistics_cover_the_usable_training_sequences(aist_tree, aist_cache):
    dataset = cache.load_cache(aist_cache)
    train = [r for r in dataset.split("train") if not r.too_short]
    assert len(train) == 12
    frames = np.concatenate([r.frames for r in train]).astype(np.float64)
    np.testing.assert_allclose(dataset.stats["motion_mean"], frames.mean(0), atol=1e-5)
    np.testing.assert_allclose(dataset.stats["motion_std"], np.maximum(frames.std(0), 1e-6), atol=1e-5)
    features = np.concatenate([dataset.music[m].features for m in aist_tree.music_ids]).astype(np.float64)
    np.testing.assert_allclose(dataset.stats["music_mean"], features.mean(0), rtol=1e-5, atol=1e-4)
    chex.assert_shape([dataset.stats["motion_std"], dataset.stats["music_std"]], [(221,), (32,)])
    assert [r.name for r in dataset.split("val")] == sorted(aist_tree.splits["val"])


def snapshot(directory):
    return {p.relative_to(directory): p.read_bytes() for p in sorted(directory.rglob("*.npz"))}


def test_rerun_does_no_work_and_redoes_broken_files(aist_tree, aist_cache, tmp_path):
    out = tmp_path / "cache"
    shutil.copytree(aist_cache, out)
    before = snapshot(out)
    summary = preprocess(aist_tree.aist_dir, aist_tree.music_dir, out, progress=False)
    assert summary["computed_sequences"] == 0 and summary["computed_music"] == 0
    assert snapshot(out) == before
    # an interrupted run: a truncated file under the final name, a missing music file and
    # a stray temporary file
    broken = out / "motions" / "gHO_sBM_cAll_d14_mHO4_ch02.npz"
    broken.write_bytes(broken.read_bytes()[:1000])
    (out / "music" / "mBR1.npz").unlink()
    (out / "motions" / ".gBR_sBM_cAll_d01_mBR0_ch01.npz.abc.tmp").write_bytes(b"partial")
    summary = preprocess(aist_tree.aist_dir, aist_tree.music_dir, out, progress=False)
    assert summary["computed_sequences"] == 1 and summary["computed_music"] == 1
    assert snapshot(out) == before
    assert not list(out.rglob("*.tmp"))
    assert json.loads((out / "index.json").read_text()) == json.loads((aist_cache / "index.json").read_text())
    # changed settings invalidate the affected files only
    summary = preprocess(aist_tree.aist_dir, aist_tree.music_dir, out, progress=False,
                         contact_threshold_m_s=0.3, beat_source="beat_track")
    assert summary["computed_sequences"] == 19 and summary["computed_music"] == 0
    dataset = cache.load_cache(out)
    np.testing.assert_array_equal(dataset.music["mBR0"].frames_to_next_beat,
                                  music.frames_to_next_beat(dataset.music["mBR0"].beat_frames, 160, 40))


def test_two_workers_give_identical_files(aist_tree, aist_cache, tmp_path):
    out = tmp_path / "cache"
    shutil.copytree(aist_cache / "music", out / "music")  # only the motion jobs run in workers
    summary = preprocess(aist_tree.aist_dir, aist_tree.music_dir, out, workers=2, progress=False)
    assert summary["computed_sequences"] == 19
    assert snapshot(out) == snapshot(aist_cache)


def broken_tree(aist_tree, tmp_path):
    root = tmp_path / "tree"
    shutil.copytree(aist_tree.aist_dir, root / "aist")
    shutil.copytree(aist_tree.music_dir, root / "music")
    return root / "aist", root / "music"


def test_bad_motion_fails_cleanly_without_an_index(aist_tree, tmp_path, capsys):
    aist_dir, music_dir = broken_tree(aist_tree, tmp_path)
    bad = aist_dir / "motions" / "gBR_sBM_cAll_d01_mBR0_ch01.pkl"
    record = aist.load_motion_pkl(bad)
    record["smpl_poses"][5, 7] = np.nan
    bad.write_bytes(pickle.dumps(record))
    out = tmp_path / "out"
    status = cli.main(["preprocess", "--aist", str(aist_dir), "--music", str(music_dir),
                       "--out", str(out), "--workers", "1"])
    assert status == 2
    message = capsys.readouterr().err.split("error: ", 1)[1]
    assert "gBR_sBM_cAll_d01_mBR0_ch01.pkl" in message and "NaN" in message
    assert not (out / "index.json").exists()
    assert not (out / "motions" / "gBR_sBM_cAll_d01_mBR0_ch01.npz").exists()
    assert not list(out.rglob("*.tmp"))


def test_missing_music_and_bad_names_are_reported(aist_tree, tmp_path):
    aist_dir, music_dir = broken_tree(aist_tree, tmp_path)
    (music_dir / "mHO5.wav").unlink()
    with pytest.raises(DataError, match="mHO5.wav: music file not found"):
        preprocess(aist_dir, music_dir, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    shutil.copy(aist_tree.music_dir / "mHO5.wav", music_dir / "mHO5.wav")
    (aist_dir / "motions" / "gXX_sBM_cAll_d01_mXX0_ch01.pkl").write_bytes(b"")
    with pytest.raises(DataError, match="gXX_sBM_cAll_d01_mXX0_ch01.pkl: unknown genre code 'XX'"):
        preprocess(aist_dir, music_dir, tmp_path / "out", progress=False)
    with pytest.raises(DataError, match="index.json: not found"):
        cache.load_cache(tmp_path / "out")


def test_load_cache_names_a_damaged_file(aist_cache, tmp_path):
    out = tmp_path / "cache"
    shutil.copytree(aist_cache, out)
    (out / "music" / "mPO1.npz").write_bytes(b"garbage")
    with pytest.raises(DataError, match="mPO1.npz: unreadable cache file"):
        cache.load_cache(out)
    (out / "index.json").write_text("{")
    with pytest.raises(DataError, match="index.json: unreadable cache index"):
        cache.load_cache(out)
