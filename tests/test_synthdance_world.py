"""A written SynthDance world: AIST++ formats, splits, beats, repetition, plausibility, styles."""
import json
import pathlib

import chex
import numpy as np
import pytest

import slow_references
from rd_jax import skeleton
from rd_jax.data import aist, labels
from rd_jax.data import music as music_features
from rd_jax.synthdance import moves, world
from rd_jax.synthdance.styles import STYLES, TEST_MUSIC

NUM_STYLES = 4


@pytest.fixture(scope="module")
def world_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synthdance") / "world"
    world.write_world(out, num_styles=NUM_STYLES, minutes_per_style=1.0, seed=7, progress=False)
    return out


@pytest.fixture(scope="module")
def manifest(world_dir):
    return json.loads((world_dir / "synthdance.json").read_text())


@pytest.fixture(scope="module")
def dance_joints(world_dir, manifest):
    """name -> (N, 24, 3) FK joints at 60 fps, read back through rd_jax.data.aist."""
    joints = {}
    for name in manifest["sequences"]:
        motion = aist.read_smpl_motion(world_dir / "aist" / "motions" / f"{name}.pkl")
        joints[name] = skeleton.smpl_poses_to_joints(motion.poses.astype(np.float64),
                                                     motion.translation.astype(np.float64))
    return joints


def _all_bytes(root: pathlib.Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_gives_identical_bytes_and_another_seed_differs(tmp_path):
    kwargs = dict(num_styles=1, minutes_per_style=0.3, progress=False)
    world.write_world(tmp_path / "a", seed=3, **kwargs)
    world.write_world(tmp_path / "b", seed=3, **kwargs)
    world.write_world(tmp_path / "c", seed=4, **kwargs)
    first, second, other = (_all_bytes(tmp_path / name) for name in "abc")
    assert first == second
    assert len(first) > 10
    wavs = [path for path in first if path.endswith(".wav")]
    motions = [path for path in first if path.endswith(".pkl")]
    assert wavs and motions
    # another seed changes the music and every dance (names may differ too)
    assert all(first[path] != other.get(path) for path in wavs)
    assert not set(first[path] for path in motions) & set(other[path] for path in other if path.endswith(".pkl"))


def test_formats_load_through_the_aist_reader(world_dir, manifest):
    aist_dir = world_dir / "aist"
    assignment = aist.read_splits(aist_dir)
    files = aist.list_motion_files(aist_dir)
    assert sorted(f.stem for f in files) == sorted(assignment) == sorted(manifest["sequences"])
    assert aist.read_ignore_list(aist_dir) == set()
    for path in files:
        parsed = aist.parse_sequence_name(path.stem)
        record = manifest["sequences"][path.stem]
        assert parsed.genre == record["style"] == parsed.music_id[1:3]
        assert parsed.situation == ("sBM" if record["paired"] else "sFM")
        raw = aist.load_motion_pkl(path)
        assert set(raw) >= {"smpl_poses", "smpl_trans", "smpl_scaling", "smpl_loss"}
        chex.assert_shape([raw["smpl_poses"], raw["smpl_trans"], raw["smpl_scaling"]],
                          [(record["num_frames"], 72), (record["num_frames"], 3), (1,)])
        # AIST++ stores translation times the scaling (about 90-100): metres come back on division
        assert 80 < float(raw["smpl_scaling"][0]) < 110
        frames = aist.motion_pkl_to_frames(path)
        chex.assert_shape(frames, (-(-record["num_frames"] // 3), 219))
        assert np.isfinite(frames).all()
    for music_id, piece in manifest["pieces"].items():
        samples, sr = music_features.load_audio(aist.find_music_file(world_dir / "music", music_id))
        assert sr == music_features.MUSIC_SR
        assert abs(len(samples) / sr - piece["duration_s"]) < 0.01
        beats = json.loads((world_dir / "music" / f"{music_id}.beats.json").read_text())
        assert beats["beat_times_s"] == piece["beat_times_s"] and beats["bpm"] == aist.music_tempo(music_id)


def test_splits_hold_out_test_music_and_use_several_dancers(manifest):
    sequences = manifest["sequences"].values()
    music_by_split = {split: {s["music_id"] for s in sequences if s["split"] == split}
                      for split in ("train", "val", "test")}
    expected_test = {TEST_MUSIC[code] for code in manifest["styles"]}
    assert music_by_split["test"] == expected_test
    assert not expected_test & (music_by_split["train"] | music_by_split["val"])
    for code in manifest["styles"]:
        for split in ("train", "val", "test"):
            assert any(s["style"] == code and s["split"] == split for s in sequences), (code, split)
        train = [s for s in sequences if s["style"] == code and s["split"] == "train"]
        assert {s["paired"] for s in train} == {True, False}
    assert len({s["dancer"] for s in sequences}) >= 2 * NUM_STYLES


def test_paired_dances_follow_their_piece_and_unpaired_keep_their_own_tempo(manifest):
    for name, dance in manifest["sequences"].items():
        piece = manifest["pieces"][dance["music_id"]]
        if dance["paired"]:
            assert dance["bpm"] == piece["bpm"] and dance["duration_s"] <= piece["duration_s"]
            count = len(dance["beat_times_s"])
            np.testing.assert_allclose(dance["beat_times_s"], piece["beat_times_s"][:count], atol=1e-6)
        else:
            low, high = STYLES[dance["style"]].tempo_range
            assert low <= dance["bpm"] <= high
            assert dance["bpm"] not in {p["bpm"] for p in manifest["pieces"].values()}


def test_accents_land_on_the_beats(manifest, dance_joints):
    """The pipeline's motion-beat detector finds the written beats, and only those."""
    for name, dance in manifest["sequences"].items():
        joints = dance_joints[name]
        detected = np.flatnonzero(labels.motion_beats(joints, fps=60.0))
        beats = np.array(dance["beat_times_s"]) * 60.0
        inner = beats[(beats > 3) & (beats < len(joints) - 4)]
        to_beat = np.abs(detected[:, None] - beats[None, :]).min(axis=1)
        to_detected = np.abs(inner[:, None] - detected[None, :]).min(axis=1)
        assert np.mean(to_beat <= 2) >= 0.95, name
        assert np.mean(to_detected <= 2) >= 0.95, name


def _phrase_signal(joints, dance, phrase, samples_per_beat=16):
    """Root-relative joint positions over one 8-beat phrase, resampled to a fixed length."""
    period = 60.0 / dance["bpm"]
    start = dance["first_beat_s"] + 8 * phrase * period
    times = start + period * np.arange(8 * samples_per_beat) / samples_per_beat
    relative = (joints - joints[:, :1]).reshape(len(joints), -1)
    frame_times = np.arange(len(joints)) / 60.0
    return np.stack([np.interp(times, frame_times, channel) for channel in relative.T], axis=1)


def test_eight_beat_phrases_repeat(manifest, dance_joints):
    same, different = [], []
    for name, dance in manifest["sequences"].items():
        pattern = STYLES[dance["style"]].phrase_pattern
        period = 60.0 / dance["bpm"]
        count = int((dance["duration_s"] - dance["first_beat_s"]) // (8 * period))
        signals = [_phrase_signal(dance_joints[name], dance, p) for p in range(count)]
        for a in range(count):
            for b in range(a + 1, count):
                # heading changes with turns; compare body shape via per-channel correlation
                x, y = signals[a] - signals[a].mean(0), signals[b] - signals[b].mean(0)
                corr = float((x * y).sum() / np.sqrt((x * x).sum() * (y * y).sum()))
                (same if pattern[a % len(pattern)] == pattern[b % len(pattern)] else different).append(corr)
    assert len(same) >= 10
    assert np.median(same) > 0.9 and np.min(same) > 0.6
    assert np.median(different) < np.median(same) - 0.2


def test_bodies_are_plausible(world_dir, manifest, dance_joints):
    for name, joints in dance_joints.items():
        feet = joints[:, moves.FOOT_JOINTS, 1]
        np.testing.assert_allclose(feet.min(axis=1), 0.0, atol=0.01, err_msg=name)
        # feet on the floor mostly stay put (the supporting foot is pinned)
        assert np.median(slow_references.planted_foot_speeds(joints)) < 0.2, name
        assert 0.6 < joints[:, 0, 1].min() and joints[:, 0, 1].max() < 1.05, name
        # hands stay clear of the trunk, knees and ankles of each other
        trunk = joints[:, [0, 3, 6, 9]]
        hands = joints[:, [20, 21, 22, 23]]
        assert np.linalg.norm(hands[:, :, None] - trunk[:, None], axis=-1).min() > 0.15, name
        assert np.linalg.norm(joints[:, 4] - joints[:, 5], axis=-1).min() > 0.1, name
        assert np.linalg.norm(joints[:, 7] - joints[:, 8], axis=-1).min() > 0.1, name
        # body joints (not the root, which also carries the yaw) inside the joint limits
        poses = aist.load_motion_pkl(world_dir / "aist" / "motions" / f"{name}.pkl")["smpl_poses"]
        body = poses.reshape(-1, 24, 3).astype(np.float64)[:, 1:]
        assert np.all(body >= moves.JOINT_LIMITS[1:, 0] - 1e-5), name
        assert np.all(body <= moves.JOINT_LIMITS[1:, 1] + 1e-5), name
        # no teleporting: joint speeds within what fast dance moves reach (hand punches ~10 m/s)
        assert (np.linalg.norm(np.diff(joints, axis=0), axis=-1) * 60).max() < 10.0, name


def test_music_beats_are_found_by_librosa(world_dir, manifest):
    """Onsets (the paper's beat source) and beat_track (the evaluation's) hit the written beats."""
    for music_id, piece in manifest["pieces"].items():
        samples, _ = music_features.load_audio(world_dir / "music" / f"{music_id}.wav")
        envelope = music_features.onset_envelope(samples)
        written = np.array(piece["beat_times_s"]) * music_features.FPS
        onsets = music_features.onset_frames(samples, envelope)
        tracked = music_features.beat_track_frames(samples, aist.music_tempo(music_id), envelope)
        onset_error = np.abs(written[:, None] - onsets[None, :]).min(axis=1)
        tracked_error = np.abs(written[:, None] - tracked[None, :]).min(axis=1)
        assert np.mean(onset_error <= 2) >= 0.95, music_id
        assert np.mean(tracked_error <= 2) >= 0.85, music_id


def _windows(joints, length=120, step=60):
    """20 fps windows of a 60 fps dance: (count, length, 24, 3)."""
    decimated = joints[::3]
    return [decimated[s:s + length] for s in range(0, len(decimated) - length + 1, step)]


def test_styles_are_separable_by_the_evaluation_style_classifier(manifest, dance_joints):
    """Acc_S machinery (kinetic + manual features, LinearSVC) on held-out dancers and music."""
    from rd_jax.evaluation import features, metrics

    sets = {"train": ([], []), "held_out": ([], [])}
    for name, dance in manifest["sequences"].items():
        target = sets["train" if dance["split"] == "train" else "held_out"]
        for window in _windows(dance_joints[name]):
            f = features.motion_features(window)
            target[0].append(np.concatenate([f["kinetic"], f["manual"]]))
            target[1].append(aist.genre_index(dance["style"]))
    classifier = metrics.train_style_classifier(np.array(sets["train"][0]), np.array(sets["train"][1]))
    accuracy = classifier.accuracy(np.array(sets["held_out"][0]), np.array(sets["held_out"][1]))
    assert len(sets["held_out"][1]) >= 4 * NUM_STYLES
    assert accuracy >= 0.8, accuracy  # chance is 1 / NUM_STYLES


def test_music_styles_are_separable(world_dir, manifest):
    """Mean MFCC + chroma of 2 s windows: train pieces vs the held-out test pieces of each style."""
    from sklearn.svm import LinearSVC

    data = {"train": ([], []), "test": ([], [])}
    for music_id, piece in manifest["pieces"].items():
        samples, sr = music_features.load_audio(world_dir / "music" / f"{music_id}.wav")
        frames = music_features.music_features(samples[:12 * sr])  # 12 s keep the test fast
        for start in range(0, len(frames) - 40, 40):
            data[piece["split"]][0].append(frames[start:start + 40].mean(axis=0))
            data[piece["split"]][1].append(piece["style"])
    x_train, x_test = np.array(data["train"][0]), np.array(data["test"][0])
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    svc = LinearSVC(C=1.0, max_iter=20000).fit((x_train - mean) / std, data["train"][1])
    assert np.mean(svc.predict((x_test - mean) / std) == np.array(data["test"][1])) >= 0.8


def test_cli_writes_a_world_and_rejects_bad_arguments(tmp_path, capsys):
    from rd_jax.cli import main

    out = tmp_path / "cli_world"
    assert main(["synthdance", "--out", str(out), "--styles", "1", "--minutes", "0.3", "--seed", "1"]) == 0
    assert (out / "aist" / "splits" / "crossmodal_test.txt").read_text().strip()
    err = capsys.readouterr().err
    # a world `train` refuses is said at once, in one line, and still written
    assert [line for line in err.splitlines() if line.startswith("warning:")] == [
        "warning: --minutes 0.3 is below the smallest SynthDance world, about 1.7 minutes per style (2 test "
        "dances and 3 others), which is written instead; `train` will refuse this world (split 'train' has "
        "music of one style only: the triplet loss needs a music piece of another style)"]
    assert main(["synthdance", "--out", str(out), "--styles", "1", "--minutes", "0.3"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["synthdance", "--out", str(tmp_path / "x"), "--styles", "11"]) == 2
    assert "--styles" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    # nothing half-written is left next to the output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cli_world"]


def test_a_failure_midway_leaves_neither_output_nor_staging(tmp_path, monkeypatch):
    calls = []

    def failing_render(plan, seed):
        calls.append(plan.name)
        if len(calls) == 3:
            raise RuntimeError("disk full")
        return real_render(plan, seed)

    real_render = world.render_dance_plan
    monkeypatch.setattr(world, "render_dance_plan", failing_render)
    with pytest.raises(RuntimeError, match="disk full"):
        world.write_world(tmp_path / "out", num_styles=1, minutes_per_style=0.3, progress=False)
    assert len(calls) == 3
    assert list(tmp_path.iterdir()) == []


def test_too_few_minutes_for_training_are_said_at_planning_time():
    """Below about 1.7 minutes per style every --minutes plans the same smallest world; with
    seed 0 its two PO training dances share one piece, which unpaired training refuses (the
    Sampler's message, as `train` gives it); 2 minutes give a third training dance on another
    piece."""
    warning = world.size_warning(world.plan_world(2, 0.5, 0), 0.5)
    assert warning.startswith("--minutes 0.5 is below the smallest SynthDance world, about 1.7 minutes per style")
    assert ("`train` will refuse this world (style PO has only mPO0 in split 'train': unpaired sampling needs a "
            "style-PO piece other than the dance's own music") in warning
    assert warning.endswith("; --minutes 2 gives a world it accepts with seed 0")
    assert world.plan_world(2, 0.5, 0) == world.plan_world(2, 1.5, 0)  # the floor
    assert world.training_refusal(world.plan_world(2, 2.0, 0)) is None
    # the CLI default and the SynthDance results' world are trainable and as large as asked
    assert all(world.size_warning(world.plan_world(4, minutes, 0), minutes) is None for minutes in (2.5, 5.0))
