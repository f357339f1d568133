"""`demo` end to end (bundled clips and a user's file, on a tiny trained run), its looping and
style choice, the printed BeatAlign against a slow reference, and bad input (one clear error,
nothing written)."""
import glob
import re
import subprocess
import tempfile
import tomllib

import chex
import imageio_ffmpeg
import librosa
import numpy as np
import pytest
import soundfile

from rd_jax import api, bundled, cli, motion
from rd_jax.data import aist, music, seeds
from rd_jax.export import FORMATS, output_paths

SECONDS = 3.0
FRAMES = int(SECONDS * motion.FPS)


@pytest.fixture
def private_tempdir(tmp_path, monkeypatch):
    """Point tempfile at an empty folder of this test, to see what the demo leaves there."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def run_demo(capsys, *args):
    """`python -m rd_jax demo ARGS` in this process -> (exit status, stdout, stderr)."""
    status = cli.main(["demo", *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def printed_beat_align(out: str) -> float:
    return float(re.search(r"^BeatAlign (\d\.\d+) over frames \[40:(\d+)\]", out, re.MULTILINE).group(1))


def reference_beat_align(joints, music_beat_frames, order=3, sigma=1.0, start=40):
    """SPEC §5 robustdancer BeatAlign, written out frame by frame over frames [start, T):
    kinematic beats are the inner frames whose summed root-relative joint speed is below that
    of every other frame within +-order; each scores exp(-d^2 / 2 sigma^2) to the nearest music beat."""
    crop = joints[start:] - joints[start:, :1]
    count = len(crop)
    speed = [0.0] + [sum(np.linalg.norm(crop[t, j] - crop[t - 1, j]) for j in range(24)) for t in range(1, count)]
    kinematic = [t for t in range(1, count - 1)
                 if all(speed[t] < speed[u] for u in range(max(0, t - order), min(count, t + order + 1)) if u != t)]
    music_beats = [b - start for b in music_beat_frames if start <= b < len(joints)]
    if not kinematic or not music_beats:
        return 0.0
    return float(np.mean([np.exp(-min(abs(k - m) for m in music_beats) ** 2 / (2 * sigma ** 2)) for k in kinematic]))


def reference_music_beats(source, seconds, folder, start_bpm=120.0):
    """beat_track frames of `source` looped to `seconds`, straight from librosa (SPEC §5)."""
    looped, _ = music.write_looped_audio(source, seconds, folder)
    y, _ = librosa.load(looped, sr=10240, mono=True)
    envelope = librosa.onset.onset_strength(y=y, sr=10240, hop_length=512)
    _, frames = librosa.beat.beat_track(onset_envelope=envelope, sr=10240, hop_length=512, start_bpm=start_bpm,
                                        tightness=100)
    return frames


def assert_demo_outputs(out_dir, stem, frames):
    """Every format of `<out_dir>/<stem>` is there, `frames` long and consistent; -> joints (T, 24, 3)."""
    paths = output_paths(out_dir / stem, FORMATS)
    assert sorted(p.name for p in out_dir.iterdir()) == sorted(p.name for p in paths.values())
    pose = np.load(paths["npy"])
    chex.assert_shape(pose, (frames, motion.POSE_DIM))
    chex.assert_tree_all_finite(pose)
    joints = np.load(paths["joints"])
    chex.assert_shape(joints, (frames, 24, 3))
    np.testing.assert_allclose(joints, motion.frames_to_joints(pose.astype(np.float64)), atol=1e-4)
    assert aist.read_smpl_motion(paths["pkl"]).poses.shape == (frames, 72)
    assert paths["bvh"].read_text().startswith("HIERARCHY")
    frame_count, seconds = imageio_ffmpeg.count_frames_and_secs(str(paths["mp4"]))
    assert frame_count == frames and abs(seconds - frames / motion.FPS) < 0.1
    assert abs(soundtrack_seconds(paths["mp4"]) - frames / motion.FPS) < 0.1  # the music runs to the end
    return joints


def soundtrack_seconds(mp4) -> float:
    """Length of the audio stream of `mp4`, decoded by ffmpeg."""
    samples = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(mp4), "-vn", "-ac", "1",
                              "-ar", "8000", "-f", "s16le", "-"], capture_output=True, check=True).stdout
    return len(samples) / 2 / 8000


def test_loop_to_length_repeats_the_clip_end_to_end():
    clip = np.arange(10, dtype=np.float32).reshape(2, 5)
    looped = music.loop_to_length(clip, 12)
    chex.assert_shape(looped, (2, 12))
    np.testing.assert_array_equal(looped[0], [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1])
    np.testing.assert_array_equal(looped[1], [5, 6, 7, 8, 9, 5, 6, 7, 8, 9, 5, 6])
    np.testing.assert_array_equal(music.loop_to_length(clip, 3), clip[:, :3])


def test_write_demo_music_loops_or_cuts_to_the_requested_length(tmp_path):
    rate = 22050
    clip = 0.5 * np.sin(2 * np.pi * 440 * np.arange(int(2.5 * rate)) / rate).astype(np.float32)
    soundfile.write(tmp_path / "clip.wav", np.stack([clip, 0.5 * clip], axis=1), rate, subtype="FLOAT")
    for seconds in (7.0, 1.0):
        folder = tmp_path / f"out{seconds:g}"
        folder.mkdir()
        path, source_seconds = music.write_looped_audio(tmp_path / "clip.wav", seconds, folder)
        written, written_rate = soundfile.read(path, always_2d=True)
        assert path.name == "clip.wav" and written_rate == rate and abs(source_seconds - 2.5) < 1e-9
        chex.assert_shape(written, (int(seconds * rate), 2))
        expected = np.resize(clip, int(seconds * rate))
        np.testing.assert_allclose(written[:, 0], expected, atol=1e-6)
        np.testing.assert_allclose(written[:, 1], 0.5 * expected, atol=1e-6)


def test_style_is_the_request_else_the_songs_own_the_model_knows_else_its_first_with_a_note():
    available = ["BR", "PO", "HO"]
    assert seeds.choose_style("house", "mBR0.wav", available) == ("HO", None)
    assert seeds.choose_style(None, "music/mPO1.wav", available) == ("PO", None)
    assert seeds.choose_style(None, "loop_tabla.flac", available, song_style="PO") == ("PO", None)
    assert seeds.choose_style(None, "music/mJB5.wav", available) == (
        "BR", "mJB5.wav: the model has no stored seeds of its style JB (Ballet Jazz); dancing in the model's "
              "first style, BR (Break); choose another with --style (BR, PO, HO)")
    assert seeds.choose_style(None, "loop_amen_full.flac", ["PO", "HO"], song_style="BR").style == "PO"
    assert seeds.choose_style(None, "my_song.mp3", ["PO", "HO"]) == (
        "PO", "my_song.mp3: its name is not an AIST++ music id (such as mBR0.wav); dancing in the model's "
              "first style, PO (Pop); choose another with --style (PO, HO)")


@pytest.mark.parametrize("name, note", [
    ("my_song.wav", "my_song.wav: its name is not an AIST++ music id (such as mBR0.wav)"),
    ("mJB5.wav", "mJB5.wav: the model has no stored seeds of its style JB (Ballet Jazz)"),
])
def test_demo_generate_and_the_api_pick_the_same_style_for_a_song_the_model_has_no_style_of(
        tiny_checkpoint, aist_tree, tmp_path, private_tempdir, capsys, name, note):
    """One rule (rd_jax.api.choose_style): the model's first style, BR here, with one note line
    saying so; before, `generate` refused such a song and the demo chose silently."""
    song = tmp_path / name
    song.write_bytes((aist_tree.music_dir / "mBR0.wav").read_bytes())
    note_line = (f"note: {note}; dancing in the model's first style, BR (Break); choose another with "
                 "--style (BR, PO, HO)")
    status, stdout, err = run_demo(capsys, "--model", tiny_checkpoint, "--music", song, "--seconds", SECONDS,
                                   "--out", tmp_path / "demo")
    assert status == 0, err
    assert err.splitlines() == [note_line] and "in style BR (Break)" in stdout
    status = cli.main(["generate", "--checkpoint", str(tiny_checkpoint), "--music", str(song), "--seconds",
                       str(SECONDS), "--formats", "npy", "--out", str(tmp_path / "generated")])
    err = capsys.readouterr().err
    assert status == 0, err
    assert err.splitlines() == [note_line]
    model = api.load_model(tiny_checkpoint)
    with pytest.warns(UserWarning, match=re.escape(note_line.removeprefix("note: "))):
        dances = api.generate(model, song, seconds=SECONDS, progress=False)
    assert dances.styles == ("BR",)
    stored_seed = model.stored_seeds().for_genre("BR")[0][0, :, :motion.POSE_DIM]
    for dance in (tmp_path / "demo" / f"{song.stem}.npy", tmp_path / "generated" / f"{song.stem}.npy"):
        np.testing.assert_allclose(np.load(dance)[:40], stored_seed, atol=1e-5)
    np.testing.assert_allclose(dances.frames[0, :40], stored_seed, atol=1e-5)


def test_every_bundled_clip_is_there_with_its_licence_notice():
    notice = (bundled.MUSIC_DIR / "NOTICE.md").read_text()
    assert "sonic-pi-samples" in notice and "3.2.2~repack-8" in notice
    for name, clip in bundled.BUNDLED_CLIPS.items():
        info = soundfile.info(bundled.MUSIC_DIR / clip.file)
        assert 6.0 < info.duration < 11.0 and info.samplerate == 44100, name
        row = next(line for line in notice.splitlines() if f"`{clip.file}`" in line)
        assert f"`{name}`" in row and "freesound.org/people/" in row and "CC0" in row
        assert clip.style in aist.GENRES


def test_every_asset_ships_as_package_data():
    patterns = tomllib.loads((bundled.ASSETS.parents[1] / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["rd_jax"]
    package = bundled.ASSETS.parent
    shipped = {name for pattern in patterns for name in glob.glob(pattern, root_dir=package, recursive=True)
               if (package / name).is_file()}
    assets = {str(path.relative_to(package)) for path in bundled.ASSETS.rglob("*") if path.is_file()}
    assert bundled.BUNDLED_MODEL.is_dir() and any(name.startswith("assets/bundled_model/checkpoints/") for name in assets)
    assert shipped == assets


def test_demo_runs_the_bundled_model_by_default(tmp_path, private_tempdir, capsys):
    out = tmp_path / "demo_output"
    status, stdout, err = run_demo(capsys, "--clip", "safari", "--seconds", SECONDS, "--out", out)
    assert status == 0, err
    joints = assert_demo_outputs(out, "loop_safari", FRAMES)
    stored = seeds.load_style_seeds(bundled.BUNDLED_MODEL / seeds.STYLE_SEEDS_FILE)
    assert set(clip.style for clip in bundled.BUNDLED_CLIPS.values()) <= set(stored.genres)
    np.testing.assert_allclose(np.load(out / "loop_safari.npy")[:40], stored.for_genre("HO")[0][0, :, :motion.POSE_DIM],
                               atol=1e-5)
    # a trained model moves every joint after the seed, and stays on the skeleton's scale
    assert np.linalg.norm(np.diff(joints[40:] - joints[40:, :1], axis=0), axis=-1).mean() > 1e-3
    assert np.abs(joints - joints[:, :1]).max() < 2.0
    assert f"model: {bundled.BUNDLED_MODEL}" in stdout and "in style HO (House)" in stdout
    beats = reference_music_beats(bundled.MUSIC_DIR / "loop_safari.flac", SECONDS, tmp_path)
    assert printed_beat_align(stdout) == pytest.approx(reference_beat_align(joints, beats), abs=5e-4)
    assert list(private_tempdir.iterdir()) == []
    # The demo is the Python API (rd_jax.generate) on the looped clip: the same dance (to the files' float rounding).
    looped, _ = music.write_looped_audio(bundled.MUSIC_DIR / "loop_safari.flac", float(SECONDS), tmp_path)
    dances = api.generate(api.load_model("bundled"), looped, seconds=float(SECONDS), style="HO", progress=False)
    np.testing.assert_allclose(np.load(out / "loop_safari.npy"), dances.frames[0], atol=1e-5)


def test_demo_on_a_bundled_clip_writes_every_format_and_prints_its_beat_align(
        tiny_checkpoint, tmp_path, private_tempdir, capsys):
    out = tmp_path / "demo_output"
    status, stdout, err = run_demo(capsys, "--model", tiny_checkpoint, "--clip", "tabla", "--seconds", SECONDS,
                                   "--out", out)
    assert status == 0, err
    joints = assert_demo_outputs(out, "loop_tabla", FRAMES)
    stored_seed = seeds.load_style_seeds(tiny_checkpoint / seeds.STYLE_SEEDS_FILE).for_genre("PO")[0][0]
    np.testing.assert_allclose(np.load(out / "loop_tabla.npy")[:40], stored_seed[:, :motion.POSE_DIM], atol=1e-5)
    assert "in style PO (Pop)" in stdout and "cut to 3 s" in stdout
    for path in output_paths(out / "loop_tabla", FORMATS).values():
        assert path.name in stdout
    beats = reference_music_beats(bundled.MUSIC_DIR / "loop_tabla.flac", SECONDS, tmp_path)
    assert printed_beat_align(stdout) == pytest.approx(reference_beat_align(joints, beats), abs=5e-4)
    assert list(private_tempdir.iterdir()) == []  # the looped music is cleaned up


def test_demo_on_a_users_file_loops_it_and_picks_a_style(tiny_checkpoint, aist_tree, tmp_path, private_tempdir,
                                                          capsys):
    song = tmp_path / "mHO5.wav"  # an AIST++ music id: House, 135 BPM
    samples, rate = soundfile.read(aist_tree.music_dir / "mHO5.wav")
    soundfile.write(song, samples[:int(2.5 * rate)], rate)
    out = tmp_path / "mine"
    status, stdout, err = run_demo(capsys, "--model", tiny_checkpoint, "--music", song, "--seconds", 4,
                                   "--out", out)
    assert status == 0, err
    joints = assert_demo_outputs(out, "mHO5", 80)
    assert "in style HO (House)" in stdout and "(2.50 s, looped to 4 s)" in stdout
    beats = reference_music_beats(song, 4.0, tmp_path, start_bpm=aist.music_tempo("mHO5"))
    assert printed_beat_align(stdout) == pytest.approx(reference_beat_align(joints, beats), abs=5e-4)
    assert list(private_tempdir.iterdir()) == []


@pytest.mark.parametrize("case, message", [
    ("missing_music", "nowhere.mp3: audio file not found"),
    ("silent_music", "quiet.wav: audio is silent"),
    ("unreadable_music", "broken.wav: cannot decode audio"),
    ("seconds_too_short", "--seconds must be longer than the 2 s seed"),
    ("missing_model", "no_model: no such directory"),
    ("style_not_in_model", "no stored style seeds for style 'JB'"),
])
def test_bad_input_is_one_clear_error_and_writes_nothing(
        tiny_checkpoint, case, message, tmp_path, private_tempdir, capsys):
    model, extra = tiny_checkpoint, []
    if case == "missing_music":
        extra = ["--music", tmp_path / "nowhere.mp3"]
    elif case == "silent_music":
        soundfile.write(tmp_path / "quiet.wav", np.zeros(3 * 22050, np.float32), 22050)
        extra = ["--music", tmp_path / "quiet.wav"]
    elif case == "unreadable_music":
        (tmp_path / "broken.wav").write_bytes(b"RIFF but not audio")
        extra = ["--music", tmp_path / "broken.wav"]
    elif case == "seconds_too_short":
        extra = ["--seconds", 2]
    elif case == "missing_model":
        model = tmp_path / "no_model"
    elif case == "style_not_in_model":
        extra = ["--style", "JB"]
    before = sorted(tmp_path.rglob("*"))
    status, _, err = run_demo(capsys, "--model", model, "--out", tmp_path / "out", *extra)
    assert status == 2
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and message in lines[0], err
    assert sorted(tmp_path.rglob("*")) == before  # no output folder, no temporary file
