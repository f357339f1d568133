"""`generate` end to end on a tiny trained checkpoint: every seed kind and format, stored style
seeds, bad inputs (each a clear UserError with nothing written)."""
import json
import shutil
import subprocess
import sys
import types

import chex
import imageio_ffmpeg
import jax
import numpy as np
import pytest
import soundfile

from rd_jax import cli, motion, workdir as workdir_lib
from rd_jax.data import aist, seeds
from rd_jax.data.cache import load_cache
from rd_jax.export import FORMATS, output_paths, read_bvh, write_bvh
from rd_jax.training import checkpoint, config as config_lib, state as state_lib

SECONDS = 3.0
FRAMES = int(SECONDS * motion.FPS)


def generate(capsys, *args):
    """Run `python -m rd_jax generate ARGS` in this process -> (exit status, stderr)."""
    status = cli.main(["generate", *map(str, args)])
    return status, capsys.readouterr().err


@pytest.fixture(scope="module")
def seed_files(aist_tree, tmp_path_factory):
    """One seed motion of each file kind, all the same 60 fps training dance."""
    folder = tmp_path_factory.mktemp("seeds")
    pkl = aist_tree.motion_path(aist_tree.splits["train"][0])
    smpl = aist.read_smpl_motion(pkl)
    np.save(folder / "seed.npy", aist.motion_pkl_to_frames(pkl))
    write_bvh(folder / "seed.bvh", aist.smpl_to_frames(smpl.poses, smpl.translation), fps=60)
    return {"npy": folder / "seed.npy", "pkl": pkl, "bvh": folder / "seed.bvh"}


def test_train_stores_style_seeds_of_the_training_split(tiny_checkpoint, aist_cache):
    stored = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE)
    dataset = load_cache(aist_cache)
    train = {record.name: record for record in dataset.split("train") if not record.too_short}
    assert stored.genres == ["BR", "PO", "HO"]
    chex.assert_shape([stored.seed_frames, stored.exemplar_frames], (12, 40, motion.FRAME_DIM))
    for i, genre in enumerate(stored.genre):
        seed_record, exemplar_record = train[stored.seed_source[i]], train[stored.exemplar_source[i]]
        assert seed_record.genre == exemplar_record.genre == genre
        assert stored.seed_source[i] != stored.exemplar_source[i]
        np.testing.assert_array_equal(stored.seed_frames[i], seed_record.frames[:40])
        start = stored.exemplar_start[i]
        np.testing.assert_array_equal(stored.exemplar_frames[i], exemplar_record.frames[start:start + 40])
    seeds_of_po, _ = stored.for_genre("PO")
    chex.assert_shape(seeds_of_po, (4, 40, motion.FRAME_DIM))
    # the same cache gives the same file
    again = seeds.load_style_seeds(seeds.save_style_seeds(dataset, tiny_checkpoint.parent / "again.npz"))
    np.testing.assert_array_equal(again.seed_frames, stored.seed_frames)


@pytest.mark.parametrize("seed_kind", ["npy", "pkl", "bvh", "stored"])
def test_generate_writes_every_format_at_the_requested_length(
        tiny_checkpoint, aist_tree, seed_files, seed_kind, tmp_path, capsys):
    song = aist_tree.music_dir / "mPO1.wav"
    out = tmp_path / "out"
    seed_args = [] if seed_kind == "stored" else ["--seed-motion", seed_files[seed_kind]]
    status, err = generate(capsys, "--checkpoint", tiny_checkpoint, "--music", song, *seed_args,
                           "--seconds", SECONDS, "--out", out, "--formats", ",".join(FORMATS))
    assert status == 0, err
    paths = output_paths(out / "mPO1", FORMATS)
    assert sorted(p.name for p in out.iterdir()) == sorted(p.name for p in paths.values())
    frames = np.load(paths["npy"])
    chex.assert_shape(frames, (FRAMES, motion.POSE_DIM))
    assert np.isfinite(frames).all()
    chex.assert_shape(np.load(paths["joints"]), (FRAMES, 24, 3))
    np.testing.assert_allclose(np.load(paths["joints"]), motion.frames_to_joints(frames.astype(np.float64)),
                               atol=1e-4)
    smpl = aist.read_smpl_motion(paths["pkl"])
    assert smpl.poses.shape == (FRAMES, 72) and smpl.fps == motion.FPS
    bvh_frames, bvh_fps = read_bvh(paths["bvh"])
    assert bvh_frames.shape == (FRAMES, motion.POSE_DIM) and bvh_fps == motion.FPS
    frame_count, seconds = imageio_ffmpeg.count_frames_and_secs(str(paths["mp4"]))
    assert frame_count == FRAMES and abs(seconds - SECONDS) < 0.1
    # the first 40 frames are the seed itself
    if seed_kind == "stored":
        expected_seed = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE).for_genre("PO")[0][0]
    else:
        from rd_jax.api import load_seed_motion
        expected_seed = load_seed_motion(seed_files[seed_kind])[:40]
    np.testing.assert_allclose(frames[:40], expected_seed[:, :motion.POSE_DIM], atol=1e-5)
    assert np.abs(np.diff(frames[40:], axis=0)).max() > 0  # it moves after the seed


def test_samples_from_stored_seeds_differ_and_a_long_dance_loops_the_song(
        tiny_checkpoint, aist_tree, tmp_path, capsys):
    song = aist_tree.music_dir / "mHO4.wav"  # 8 s
    status, err = generate(capsys, "--checkpoint", tiny_checkpoint, "--music", song, "--samples", 2,
                           "--seconds", 9, "--out", tmp_path, "--formats", "npy", "--beats", "beat_track")
    assert status == 0, err
    first, second = np.load(tmp_path / "mHO4_sample0.npy"), np.load(tmp_path / "mHO4_sample1.npy")
    chex.assert_shape([first, second], (180, motion.POSE_DIM))
    assert np.abs(first - second).max() > 1e-3
    stored_seeds, _ = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE).for_genre("HO")
    np.testing.assert_allclose(second[:40], stored_seeds[1][:, :motion.POSE_DIM], atol=1e-5)


def test_generate_hands_the_rollout_the_motion_exemplar_it_asks_for(
        tiny_checkpoint, aist_tree, tmp_path, capsys, monkeypatch):
    """`--motion-exemplar seed` conditions each dance on its own seed clip (the paper); without
    the flag the tiny checkpoint's rollout config (the `tiny` preset's "style_dance") takes the
    stored exemplar of another dance of the style, as before."""
    from rd_jax.generation import rollout as rollout_lib
    real, seen = rollout_lib.prepare_rollout, []

    def recording(model, params, seed_frames, music_features, frames_to_next_beat, motion_exemplar, *args, **kwargs):
        seen.append((np.array(seed_frames), np.array(motion_exemplar)))
        return real(model, params, seed_frames, music_features, frames_to_next_beat, motion_exemplar, *args, **kwargs)

    monkeypatch.setattr(rollout_lib, "prepare_rollout", recording)
    stored_seeds, stored_exemplars = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE).for_genre("HO")
    assert np.abs(stored_seeds[:2] - stored_exemplars[:2]).max() > 0.1  # two different choices
    song = aist_tree.music_dir / "mHO4.wav"
    dances = {}
    for flag, expected in ((["--motion-exemplar", "seed"], stored_seeds[:2]), ([], stored_exemplars[:2])):
        out = tmp_path / (flag[-1] if flag else "default")
        status, err = generate(capsys, "--checkpoint", tiny_checkpoint, "--music", song, "--samples", 2,
                               "--seconds", 2.5, "--out", out, "--formats", "npy", *flag)
        assert status == 0, err
        np.testing.assert_array_equal(seen[-1][0], stored_seeds[:2])
        np.testing.assert_array_equal(seen[-1][1], expected)
        dances[out.name] = np.load(out / "mHO4_sample1.npy")
    assert np.abs(dances["seed"][40:] - dances["default"][40:]).max() > 1e-4  # the exemplar steers the dance
    with pytest.raises(SystemExit) as refused:  # argparse's usage error
        generate(capsys, "--checkpoint", tiny_checkpoint, "--music", song, "--out", tmp_path / "x",
                 "--motion-exemplar", "middle")
    assert refused.value.code == 2 and "invalid choice: 'middle'" in capsys.readouterr().err


def test_generate_into_a_log_prints_its_summary_line_only(tiny_checkpoint, aist_tree, tmp_path):
    """Output that is not a terminal (a log file, CI) gets no library log lines (orbax's
    read-only notes) and no progress-bar drawing, with two songs' nested bars."""
    songs = [aist_tree.music_dir / "mBR0.wav", aist_tree.music_dir / "mPO1.wav"]
    result = subprocess.run([sys.executable, "-m", "rd_jax", "generate", "--checkpoint", str(tiny_checkpoint),
                             "--music", *map(str, songs), "--seconds", str(SECONDS), "--out", str(tmp_path),
                             "--formats", "npy,mp4"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    assert result.stdout == f"2 dances of 2 songs -> {tmp_path}\n"


@pytest.fixture(scope="module")
def bad_audio(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bad_audio")
    (folder / "mBR0.wav").write_bytes(b"RIFF not really a wave file")
    soundfile.write(folder / "silent.wav", np.zeros(22050 * 3, np.float32), 22050)
    return folder


def mismatched_config_workdir(tiny_checkpoint, tmp_path, where):
    """A copy of the tiny run whose config.json, or whose checkpoint, says model_dim 32."""
    saved = json.loads((tiny_checkpoint / "config.json").read_text())
    saved["model"]["model_dim"] = 32
    workdir = tmp_path / f"mismatch_{where}"
    if where == "config.json":
        shutil.copytree(tiny_checkpoint, workdir)
        (workdir / "config.json").write_text(json.dumps(saved))
        return workdir
    params, _, _ = workdir_lib.load_params(tiny_checkpoint)
    train_config = config_lib.TrainConfig.from_dict(saved)
    train_state = state_lib.create_train_state(params, state_lib.make_optimizer(train_config))
    manager = workdir_lib.open_manager(workdir)
    checkpoint.save(manager, train_state, jax.random.key(0), {}, saved)
    manager.close()
    shutil.copy(tiny_checkpoint / seeds.STYLE_SEEDS_FILE, workdir)
    return workdir


@pytest.mark.parametrize("case, message", [
    ("unreadable_audio", "mBR0.wav: cannot decode audio"),
    ("silent_audio", "silent.wav: audio is silent"),
    ("second_song_silent", "silent.wav: audio is silent"),
    ("short_seed", "seed.npy: seed motion has 39 frames"),
    ("one_frame_seed", "seed.pkl: seed motion has 1 frame at 20 fps (1 at 60 fps); at least 40 are needed"),
    ("config_json_mismatch", "does not match"),
    ("checkpoint_params_mismatch", "parameters do not match its model config"),
    ("no_checkpoint", "holds no checkpoints"),
    ("unknown_style", "unknown style 'Salsa'"),
    ("style_not_in_checkpoint", "no stored style seeds for style 'JB'"),
    ("seconds_too_short", "mBR0.wav: the dance would have 1 frame (--seconds 0.05); it must be longer than "
                          "its 40-frame seed"),
    ("unknown_format", "unknown output format"),
    ("out_is_a_file", "is not a directory"),
])
def test_bad_input_is_one_clear_error_and_writes_nothing(
        tiny_checkpoint, aist_tree, bad_audio, case, message, tmp_path, capsys):
    good_song = aist_tree.music_dir / "mBR0.wav"
    workdir, songs, extra = tiny_checkpoint, [good_song], []
    if case == "unreadable_audio":
        songs = [bad_audio / "mBR0.wav"]
    elif case == "silent_audio":
        songs = [bad_audio / "silent.wav"]
        extra = ["--style", "BR"]
    elif case == "second_song_silent":
        songs = [good_song, bad_audio / "silent.wav"]
        extra = ["--style", "BR"]
    elif case == "one_frame_seed":
        smpl = aist.read_smpl_motion(aist_tree.motion_path(aist_tree.splits["train"][0]))
        aist.write_motion_pkl(tmp_path / "seed.pkl", smpl.poses[:1], smpl.translation[:1])
        extra = ["--seed-motion", tmp_path / "seed.pkl"]
    elif case == "short_seed":
        np.save(tmp_path / "seed.npy", aist.motion_pkl_to_frames(aist_tree.motion_path(aist_tree.splits["train"][0]))[:39])
        extra = ["--seed-motion", tmp_path / "seed.npy"]
    elif case == "config_json_mismatch":
        workdir = mismatched_config_workdir(tiny_checkpoint, tmp_path, "config.json")
    elif case == "checkpoint_params_mismatch":
        workdir = mismatched_config_workdir(tiny_checkpoint, tmp_path, "checkpoint")
    elif case == "no_checkpoint":
        workdir = tmp_path / "empty_run"
        workdir.mkdir()
    elif case == "unknown_style":
        extra = ["--style", "Salsa"]
    elif case == "style_not_in_checkpoint":
        extra = ["--style", "Ballet Jazz"]
    elif case == "seconds_too_short":
        extra = ["--seconds", "0.05"]
    elif case == "unknown_format":
        extra = ["--formats", "npy,gif"]
    out = tmp_path / "out"
    if case == "out_is_a_file":
        out.write_text("not a folder")
    before = sorted(tmp_path.rglob("*"))
    status, err = generate(capsys, "--checkpoint", workdir, "--music", *songs, "--out", out,
                           "--formats", "npy,bvh", *extra)
    assert status == 2
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], err
    assert sorted(tmp_path.rglob("*")) == before  # nothing written, not even a temporary file


def test_sample_seeds_and_exemplars_follow_the_documented_choice(tiny_checkpoint, tmp_path):
    from rd_jax.generation.inputs import seeds_and_exemplars
    stored = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE)
    stored_seeds, stored_exemplars = stored.for_genre("HO")
    clip = np.random.default_rng(0).normal(size=(100, motion.FRAME_DIM)).astype(np.float32)
    # a seed file: evenly spaced windows; exemplars stored for --style, else the windows themselves
    seed, exemplar = seeds_and_exemplars("HO", 5, clip, stored, 40)
    chex.assert_shape([seed, exemplar], (5, 40, motion.FRAME_DIM))
    np.testing.assert_array_equal(seed[1], clip[15:55])
    np.testing.assert_array_equal(exemplar, stored_exemplars[[0, 1, 2, 3, 0]])
    seed, exemplar = seeds_and_exemplars(None, 2, clip, None, 40)
    np.testing.assert_array_equal(seed, exemplar)
    np.testing.assert_array_equal(seed[1], clip[60:])
    # stored seeds: seed i and exemplar i, cycling
    seed, exemplar = seeds_and_exemplars("HO", 6, None, stored, 40)
    np.testing.assert_array_equal(seed, stored_seeds[[0, 1, 2, 3, 0, 1]])
    np.testing.assert_array_equal(exemplar, stored_exemplars[[0, 1, 2, 3, 0, 1]])


def test_rollout_settings_are_the_checkpoints_with_the_given_flags_applied():
    import argparse

    from rd_jax.cli import generate
    from rd_jax.errors import UserError
    from rd_jax.generation import options
    from rd_jax.rollout_config import RolloutConfig

    parser = argparse.ArgumentParser()
    generate.add_arguments(parser)
    base = ["--checkpoint", "x", "--music", "y.wav"]
    rollout = RolloutConfig(beat_source="beat_track", ground=True, upright_deg=12.0)

    def settings(flags, latent_dim=16, base_settings=rollout):
        overrides = options.rollout_overrides(parser.parse_args(base + flags))
        return options.apply_rollout_overrides(base_settings, types.SimpleNamespace(latent_dim=latent_dim), overrides)

    assert settings([]) == rollout
    assert settings(["--beats", "onset", "--no-ground", "--plant-feet", "--plant-floor-feet", "--upright", "0",
                     "--joint-limits", "2.5", "--dropout-sampling", "--sampling-dropout", "0.05",
                     "--latent-candidates", "16", "--latent-scale", "1.5", "--motion-exemplar", "seed"]) == RolloutConfig(
        beat_source="onset", ground=False, plant_feet=True, plant_floor_feet=True, upright_deg=0.0, joint_limit_sigmas=2.5,
        dropout_sampling=True, sampling_dropout=0.05, latent_candidates=16, latent_scale=1.5, motion_exemplar="seed")
    seeded = RolloutConfig(motion_exemplar="seed")
    assert settings([], base_settings=seeded).motion_exemplar == "seed"
    assert settings(["--motion-exemplar", "style_dance"], base_settings=seeded).motion_exemplar == "style_dance"
    with pytest.raises(UserError, match="upright_deg"):
        settings(["--upright", "200"])
    with pytest.raises(UserError, match="latent_candidates"):
        settings(["--latent-candidates", "0"])
    assert settings(["--latent-candidates", "1"], latent_dim=0).latent_candidates == 1
    with pytest.raises(UserError, match="needs a model with a latent"):
        settings(["--latent-candidates", "4"], latent_dim=0)
    with pytest.raises(UserError, match="latent_scale=2.0 needs a model with a latent"):
        settings(["--latent-scale", "2"], latent_dim=0)
    with pytest.raises(UserError, match="latent_scale must be in"):
        settings(["--latent-scale", "-1"])
