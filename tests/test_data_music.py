"""Music features at 20 fps on generated click tracks in several formats and rates."""
import fcntl
import pathlib
import subprocess
import sys
import time

import chex
import numpy as np
import pytest
import soundfile

import slow_references
from aist_fixture import click_track
from rd_jax import bundled
from rd_jax.data import music
from rd_jax.data.aist import DataError

BPM = 120.0  # one click every 10 frames at 20 fps
REPO = pathlib.Path(__file__).resolve().parents[1]


def clicks_from(offset_s, seconds, rate, channels=1):
    """A 120 BPM click track whose first click is at offset_s."""
    track = click_track(BPM, seconds - offset_s, rate, channels=channels)
    pad = np.zeros((int(round(offset_s * rate)),) + track.shape[1:], np.float32)
    return np.concatenate([pad, track])


@pytest.mark.parametrize("extension, rate, channels", [
    ("wav", 22050, 1), ("flac", 44100, 2), ("ogg", 48000, 1), ("wav", 10240, 2), ("mp3", 44100, 2),
])
def test_any_format_rate_and_channel_count(tmp_path, extension, rate, channels):
    path = tmp_path / f"clicks.{extension}"
    soundfile.write(path, clicks_from(0.25, 4.0, rate, channels), rate)
    samples, sr = music.load_audio(path)
    assert sr == music.MUSIC_SR
    chex.assert_rank(samples, 1)
    chex.assert_type(samples, np.float32)
    assert abs(len(samples) - 4.0 * music.MUSIC_SR) <= 2
    features = music.music_features(samples)
    chex.assert_shape(features, (music.num_frames(len(samples)), 32))
    assert np.isfinite(features).all()
    onsets = music.onset_frames(samples)
    clicks = np.arange(5, 80, 10)  # 0.25 s + k * 0.5 s at 20 fps
    # librosa's onset envelope peaks at the click's frame or one frame (50 ms) after it
    assert len(onsets) == len(clicks)
    assert np.all((onsets - clicks >= 0) & (onsets - clicks <= 1)), onsets


def test_frame_count_is_ceil_of_samples_over_hop():
    for num_samples in (30720, 30721, 31231, 31232):
        y = np.random.default_rng(0).normal(size=num_samples).astype(np.float32) * 0.1
        expected = -(-num_samples // 512)
        chex.assert_shape(music.music_features(y), (expected, 32))
        chex.assert_shape(music.onset_envelope(y), (expected,))
    assert music.num_frames(30720) == 60 and music.num_frames(30721) == 61


def test_features_split_into_mfcc_and_chroma():
    import librosa

    y = clicks_from(0.0, 3.0, music.MUSIC_SR)
    features = music.music_features(y)
    mfcc = librosa.feature.mfcc(y=y, sr=music.MUSIC_SR, n_mfcc=20, hop_length=512)
    np.testing.assert_allclose(features[:, :20], mfcc[:, :60].T, rtol=1e-5, atol=1e-3)
    chroma = features[:, 20:]
    assert (chroma >= 0).all() and (chroma <= 1 + 1e-6).all()


def test_beat_track_follows_the_click_tempo():
    y = clicks_from(0.0, 12.0, music.MUSIC_SR)
    beats = music.beat_track_frames(y, start_bpm=BPM)
    assert len(beats) >= 15
    np.testing.assert_array_equal(np.diff(beats), 10)
    assert np.all(beats % 10 <= 1)


@pytest.mark.parametrize("beats, num_frames, cap", [
    ([3, 10, 55], 60, 40), ([0, 5, 5, 2], 12, 3), ([], 7, 40), ([100], 20, 40), ([59], 60, 40),
])
def test_frames_to_next_beat_matches_slow_reference(beats, num_frames, cap):
    fast = music.frames_to_next_beat(np.array(beats, dtype=np.int64), num_frames, cap)
    chex.assert_shape(fast, (num_frames,))
    chex.assert_type(fast, np.int32)
    np.testing.assert_array_equal(fast, slow_references.frames_to_next_beat(sorted(beats), num_frames, cap))


def test_analyze_music_of_a_fixture_file(aist_tree):
    path = aist_tree.music_dir / "mBR0.wav"  # 80 BPM: a click every 15 frames
    onset = music.analyze_music(path)
    chex.assert_shape(onset.features, (160, 32))
    chex.assert_shape(onset.frames_to_next_beat, (160,))
    assert onset.duration_s == pytest.approx(8.0, abs=1e-3)
    np.testing.assert_array_equal(
        onset.frames_to_next_beat, music.frames_to_next_beat(onset.onset_frames, 160, 40))
    tracked = music.analyze_music(path, beat_source="beat_track", beat_cap=20)
    np.testing.assert_array_equal(
        tracked.frames_to_next_beat, music.frames_to_next_beat(tracked.beat_frames, 160, 20))
    np.testing.assert_array_equal(np.diff(tracked.beat_frames), 15)
    with pytest.raises(DataError, match="beat source"):
        music.analyze_music(path, beat_source="drums")


def test_bad_audio_gives_clear_errors(tmp_path):
    rate = 22050
    cases = {
        "silent.wav": np.zeros(rate * 3, np.float32),
        "short.wav": clicks_from(0.0, 1.0, rate),
        "empty.wav": np.zeros(0, np.float32),
    }
    for name, samples in cases.items():
        soundfile.write(tmp_path / name, samples, rate)
    nan = clicks_from(0.0, 3.0, rate)
    nan[100] = np.nan
    soundfile.write(tmp_path / "nan.wav", nan, rate, subtype="FLOAT")
    (tmp_path / "garbage.wav").write_bytes(b"RIFF\x00\x00not audio at all" * 10)
    expected = {"silent.wav": "silent", "short.wav": "too short", "empty.wav": "empty",
                "nan.wav": "NaN", "garbage.wav": "cannot decode", "missing.wav": "not found"}
    for name, message in expected.items():
        with pytest.raises(DataError, match=f"{name}: .*{message}"):
            music.load_audio(tmp_path / name)


def cut_audio(tmp_path, extension, size):
    """The first `size` bytes of a 3 s click track written as `extension`."""
    whole = tmp_path / f"whole.{extension}"
    soundfile.write(whole, clicks_from(0.25, 3.0, 22050), 22050)
    return whole.read_bytes()[:size]


@pytest.mark.parametrize("name, contents, reason", [
    ("empty.wav", lambda tmp_path: b"", "the file is empty (0 bytes)"),
    ("notes.wav", lambda tmp_path: b"some notes, renamed\n" * 20, "not an audio file (unrecognised format; "
                                                                  "wav, flac, ogg and mp3 are read)"),
    ("notes.mp3", lambda tmp_path: b"some notes, renamed\n" * 20, "not an audio file (unrecognised format"),
    ("cut.flac", lambda tmp_path: (bundled.MUSIC_DIR / "loop_amen_full.flac").read_bytes()[:20000],
     "truncated or corrupt FLAC file"),  # undecodable, or (with ffmpeg installed) shorter than its header says
    ("cut.wav", lambda tmp_path: cut_audio(tmp_path, "wav", 30), "truncated or corrupt WAV file"),
    ("cut.mp3", lambda tmp_path: cut_audio(tmp_path, "mp3", 100), "truncated or corrupt MP3 file"),
])
def test_an_undecodable_file_is_named_for_what_is_wrong_with_it(tmp_path, capfd, name, contents, reason):
    """The decoders' own exceptions carry no text (EOFError, NoBackendError): the file's size and
    first bytes tell an empty file, a file that is not audio and a truncated one apart; no
    decoder note reaches the terminal."""
    path = tmp_path / name
    path.write_bytes(contents(tmp_path))
    capfd.readouterr()
    with pytest.raises(DataError) as error:
        music.load_audio(path)
    assert str(error.value).startswith(f"{path}: cannot decode audio: {reason}")
    assert capfd.readouterr() == ("", "")


def test_a_broken_mp3_is_one_error_without_decoder_notes(tmp_path, capfd):
    """libmpg123 prints notes about a broken mp3 straight to file descriptor 2; the error is
    all the user sees."""
    path = tmp_path / "broken.mp3"
    path.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    with pytest.raises(DataError, match="broken.mp3: cannot decode audio"):
        music.load_audio(path)
    captured = capfd.readouterr()
    assert captured.err == "" and captured.out == ""


def test_librosa_kernels_are_loaded_by_one_process_at_a_time():
    """import_librosa waits while another process holds its lock: two processes compiling
    librosa's numba kernels into the cache at once can leave it corrupt (every later call of a
    kernel then segfaults), so they load them one at a time."""
    script = ("import sys, time\n"
              "from rd_jax.data import music\n"
              "music.import_librosa()\n"
              "print('loaded', flush=True)\n"
              "sys.stdin.readline()\n"
              "music.import_librosa.__wrapped__()  # the modules are loaded: only the lock is left\n"
              "print(time.time(), flush=True)\n")
    process = subprocess.Popen([sys.executable, "-c", script], cwd=REPO, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline() == "loaded\n"
        with open(music.librosa_lock_path(), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            process.stdin.write("go\n")
            process.stdin.flush()
            time.sleep(2.0)
            released = time.time()
            fcntl.flock(lock, fcntl.LOCK_UN)
        out, _ = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0
    assert float(out) >= released, "import_librosa went on while another process held the lock"


def test_librosa_beat_kernel_is_cached_on_disk():
    """The one librosa kernel marked cache=False is compiled into numba's cache like the others
    (else every process compiles it again), and numba.guvectorize is numba's own afterwards."""
    script = ("import numba\n"
              "original = numba.guvectorize\n"
              "from rd_jax.data import music\n"
              "librosa = music.import_librosa()\n"
              "kernel = vars(librosa.beat)['__beat_local_score']\n"
              "print(kernel.gufunc_builder.cache, numba.guvectorize is original)\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True"]
