"""Music features at exactly 20 fps (SPEC §1.4).

Audio is loaded mono at 10240 Hz so that a hop of 512 samples is 1/20 s. Frame t is centred
on sample 512 t (time t / 20 s) and exists while that time lies inside the audio, so a
track of N samples has T = ceil(N / 512) frames (librosa's centred framing gives
floor(N / 512) + 1, from which the trailing frame past the end is dropped).
"""
from __future__ import annotations

import contextlib
import functools
import importlib
import os
import pathlib
import sys
import tempfile
import warnings
from typing import NamedTuple

import numpy as np

from rd_jax import motion
from rd_jax.data import aist
from rd_jax.errors import DataError
from rd_jax.rollout_config import BEAT_SOURCES

MUSIC_SR = 10240
HOP = 512
FPS = MUSIC_SR // HOP
NUM_MFCC = 20
NUM_CHROMA = 12
FEATURE_DIM = NUM_MFCC + NUM_CHROMA
SILENCE_PEAK = 1e-4       # peak amplitude (-80 dBFS) below which a track counts as silent
MIN_DURATION_S = 2.0      # one 40-frame window: anything shorter cannot condition the model
HEADER_LENGTH_TOLERANCE_S = 0.1  # decoded audio may fall this short of its header's length
BEAT_TIGHTNESS = 100
DEFAULT_START_BPM = 120.0
LIBROSA_DEFAULT_SR = 22050  # librosa.load's default rate, at which librosa_default_beats tracks
# Audio past the end of what a dance needs that is still decoded and analysed with it
# (analyze_music's `seconds`): the features' own context is about 2 s (chroma_cens's CQT filters
# and smoothing window), and the rest is for what librosa computes over the whole signal (the
# onset envelope's normalisation, beat_track's tempo, MFCC's 80 dB floor under the loudest frame).
ANALYSIS_CONTEXT_S = 30.0
# librosa's modules whose numba kernels (guvectorize/vectorize with signatures) are compiled, or
# read from numba's on-disk cache, when the module is imported
LIBROSA_KERNEL_MODULES = ("librosa.util.utils", "librosa.core.audio", "librosa.core.pitch", "librosa.beat")


class MusicAnalysis(NamedTuple):
    features: np.ndarray             # (T, 32) float32: 20 MFCC then 12 chroma (CENS)
    onset_frames: np.ndarray         # (K,) int64 onset frames (< T)
    beat_frames: np.ndarray          # (M,) int64 librosa beat_track frames (< T)
    frames_to_next_beat: np.ndarray  # (T,) int32 from the beat source chosen in analyze_music
    duration_s: float


def librosa_lock_path() -> pathlib.Path:
    """The file whose exclusive lock `import_librosa` holds (one per user, in the temp folder)."""
    return pathlib.Path(tempfile.gettempdir()) / f"rd_jax-librosa-kernels-{os.getuid()}.lock"


@functools.cache
def import_librosa():
    """librosa, with its numba kernels loaded by one process of this user at a time.

    Two processes compiling the same kernels into numba's cache at once can leave its two files
    per kernel mismatched (numba issue 10128); every later call of that kernel, in any process
    using that installation, then crashes with a segmentation fault. The first process compiles
    and caches them under an exclusive lock (tens of seconds on a fresh install) while the others
    wait, then read the cache.
    """
    import fcntl

    with open(librosa_lock_path(), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            for name in LIBROSA_KERNEL_MODULES:
                with _numba_kernels_cached(name):
                    importlib.import_module(name)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
    return importlib.import_module("librosa")


@contextlib.contextmanager
def _numba_kernels_cached(module: str):
    """While `module` is first imported, numba.guvectorize caches what it compiles even where the
    module says cache=False. librosa 0.11 marks one beat kernel (`__beat_local_score`, a pure
    function of its arrays like its cached neighbours) so: compiled again by every process that
    imports librosa.beat, it took 2-3 s of every demo. Under import_librosa's lock, as the others."""
    if module in sys.modules:
        yield
        return
    import numba

    compile_kernel = numba.guvectorize

    def cached(*args, **kwargs):
        if kwargs.get("cache") is False:
            kwargs["cache"] = True
        return compile_kernel(*args, **kwargs)

    numba.guvectorize = cached
    try:
        yield
    finally:
        numba.guvectorize = compile_kernel


def num_frames(num_samples: int) -> int:
    """Frames of a track of `num_samples` at MUSIC_SR: ceil(num_samples / HOP)."""
    return -(-int(num_samples) // HOP)


@contextlib.contextmanager
def _native_stderr_silenced():
    """Point file descriptor 2 at /dev/null for the block: the mp3 decoder inside libsndfile
    (libmpg123) prints notes about a broken file straight to it, and the caller reports the
    failure in one line instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _decode(path, duration=None):
    """librosa.load at the file's own rate and channel count -> (samples (N,) or (C, N), rate);
    only the first `duration` seconds when given (None: all)."""
    librosa = import_librosa()

    with warnings.catch_warnings(), _native_stderr_silenced():
        # librosa announces its audioread fallback; a failure is reported by the caller instead
        warnings.filterwarnings("ignore", message="PySoundFile failed")
        warnings.filterwarnings("ignore", category=FutureWarning)
        return librosa.load(path, sr=None, mono=False, duration=duration)


# What an audio file starts with: (bytes at offset 0, bytes at offset 8 or b"") -> its format.
_AUDIO_SIGNATURES = ((b"RIFF", b"WAVE", "WAV"), (b"RF64", b"WAVE", "WAV"), (b"fLaC", b"", "FLAC"),
                     (b"OggS", b"", "Ogg"), (b"ID3", b"", "MP3"), (b"FORM", b"AIFF", "AIFF"),
                     (b"FORM", b"AIFC", "AIFF"))


def _audio_format(header: bytes) -> str | None:
    """The audio format a file's first 12 bytes announce (WAV, FLAC, Ogg, MP3, AIFF), else None."""
    for start, at_eight, name in _AUDIO_SIGNATURES:
        if header.startswith(start) and header[8:12].startswith(at_eight):
            return name
    if len(header) >= 2 and header[0] == 0xFF and header[1] & 0xE0 == 0xE0:
        return "MP3"  # an MPEG audio frame without an ID3 tag
    return None


def _undecodable_reason(path) -> str:
    """Why a file the decoders refused is not audio they can read, from its size and first bytes
    (the decoders' own exceptions often carry no text)."""
    path = pathlib.Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as handle:
            header = handle.read(12)
    except OSError as error:
        return f"cannot read the file ({error.strerror or error})"
    if size == 0:
        return "the file is empty (0 bytes)"
    found = _audio_format(header)
    if found is None:
        return "not an audio file (unrecognised format; wav, flac, ogg and mp3 are read)"
    return f"truncated or corrupt {found} file (it starts as {found} but does not decode)"


def _decoded_short_of_header(path, decoded_s: float, max_seconds: float | None) -> str | None:
    """Why `decoded_s` seconds are fewer than the file's header declares (a fallback decoder
    such as ffmpeg's reads a truncated FLAC up to where it breaks), else None. Only lossless
    formats, whose headers state their length exactly (an mp3's is an estimate), are checked."""
    import soundfile

    with open(path, "rb") as handle:
        found = _audio_format(handle.read(12))
    if found not in ("FLAC", "WAV", "AIFF"):
        return None
    try:
        declared = soundfile.info(str(path)).duration
    except Exception:  # a header soundfile cannot read: nothing to compare with
        return None
    expected = declared if max_seconds is None else min(declared, max_seconds)
    if decoded_s >= expected - HEADER_LENGTH_TOLERANCE_S:
        return None
    return f"truncated or corrupt {found} file (its header declares {declared:.2f} s, {decoded_s:.2f} s decode)"


def check_audio_path(path) -> pathlib.Path:
    """DataError naming `path` when it is a directory or does not exist."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise DataError(f"{path}: is a directory, not an audio file (give the song files in it)")
    if not path.is_file():
        raise DataError(f"{path}: audio file not found")
    return path


def _decoded(path, max_seconds: float | None):
    """(float samples as decoded, (N,) or (C, N), the file's own rate) of the audio file at
    `path` (its first `max_seconds` when given); DataError naming the file when it is missing,
    a directory, undecodable, empty, cut short of its header's length, or not finite."""
    path = check_audio_path(path)
    try:
        samples, native_sr = _decode(path, max_seconds)
    except Exception:  # soundfile / audioread raise assorted types, often with no message
        raise DataError(f"{path}: cannot decode audio: {_undecodable_reason(path)}") from None
    if samples.size == 0:
        raise DataError(f"{path}: audio is empty (0 samples)")
    cut_short = _decoded_short_of_header(path, samples.shape[-1] / native_sr, max_seconds)
    if cut_short:
        raise DataError(f"{path}: cannot decode audio: {cut_short}")
    if not np.all(np.isfinite(samples)):
        raise DataError(f"{path}: audio contains NaN/inf samples")
    return samples, native_sr


def _check_sound(path, mono: np.ndarray, rate: float, min_duration_s: float) -> None:
    """DataError naming the file when its (N,) mono samples at `rate` are silent (peak below
    -80 dBFS) or shorter than `min_duration_s`."""
    if np.max(np.abs(mono)) < SILENCE_PEAK:
        raise DataError(f"{path}: audio is silent (peak below {SILENCE_PEAK:g})")
    duration = mono.size / rate
    if duration < min_duration_s:
        raise DataError(f"{path}: audio is too short ({duration:.2f} s < {min_duration_s:g} s)")


def load_audio(path, min_duration_s: float = MIN_DURATION_S, max_seconds: float | None = None):
    """Read any file librosa/soundfile can decode (wav, flac, ogg, mp3; any rate, mono or
    stereo) as mono float32 at MUSIC_SR, only its first `max_seconds` when given. Returns
    (samples (N,), MUSIC_SR).

    Raises DataError naming the file when it is missing (or a directory), unreadable, empty,
    non-finite, silent (peak below -80 dBFS) or shorter than `min_duration_s`.
    """
    librosa = import_librosa()

    samples, native_sr = _decoded(path, max_seconds)
    samples = librosa.to_mono(samples)
    if native_sr != MUSIC_SR:
        samples = librosa.resample(samples, orig_sr=native_sr, target_sr=MUSIC_SR)
    _check_sound(path, samples, MUSIC_SR, min_duration_s)
    return samples.astype(np.float32), MUSIC_SR


def loop_to_length(samples: np.ndarray, num_samples: int) -> np.ndarray:
    """(C, N) audio repeated end to end and cut to (C, num_samples)."""
    repeats = -(-num_samples // samples.shape[1])
    return np.tile(samples, (1, repeats))[:, :num_samples]


def write_looped_audio(source, seconds: float, folder) -> tuple[pathlib.Path, float]:
    """Loop or cut `source` to `seconds` and write it as `<folder>/<source name>.wav` (float WAV
    at the source's rate and channels) -> (that path, the source's duration in seconds).

    Raises DataError naming `source` when it is missing, undecodable, empty, silent or too
    short (load_audio's checks).
    """
    import soundfile

    source = pathlib.Path(source)
    samples, rate = _decoded(source, None)  # load_audio's checks, at the file's own rate
    samples, rate = np.atleast_2d(samples).astype(np.float32), int(rate)
    _check_sound(source, samples.mean(axis=0), rate, MIN_DURATION_S)
    looped = loop_to_length(samples, int(np.ceil(seconds * rate)))
    path = pathlib.Path(folder) / f"{source.stem}.wav"
    soundfile.write(path, looped.T, rate, subtype="FLOAT")
    return path, samples.shape[1] / rate


def music_features(samples) -> np.ndarray:
    """(N,) mono samples at MUSIC_SR -> (ceil(N / 512), 32) float32: 20 MFCC + 12 chroma_cens."""
    librosa = import_librosa()

    y = np.asarray(samples, dtype=np.float32)
    count = num_frames(len(y))
    mfcc = librosa.feature.mfcc(y=y, sr=MUSIC_SR, n_mfcc=NUM_MFCC, hop_length=HOP)
    with warnings.catch_warnings():
        # the CQT's lowest octaves see a heavily decimated signal; librosa warns, harmlessly
        warnings.filterwarnings("ignore", message="n_fft=.* is too large for input signal")
        chroma = librosa.feature.chroma_cens(y=y, sr=MUSIC_SR, hop_length=HOP, n_chroma=NUM_CHROMA)
    return np.concatenate([mfcc[:, :count], chroma[:, :count]], axis=0).T.astype(np.float32)


def onset_envelope(samples) -> np.ndarray:
    """(N,) samples -> (ceil(N / 512),) onset strength envelope (librosa spectral flux)."""
    librosa = import_librosa()

    y = np.asarray(samples, dtype=np.float32)
    return librosa.onset.onset_strength(y=y, sr=MUSIC_SR, hop_length=HOP)[:num_frames(len(y))]


def onset_frames(samples, envelope=None) -> np.ndarray:
    """Onset frames (int64, ascending) from librosa.onset.onset_detect on the onset envelope.

    librosa's envelope peaks on the frame of a sharp click or one frame (50 ms) after it.
    """
    librosa = import_librosa()

    envelope = onset_envelope(samples) if envelope is None else envelope
    frames = librosa.onset.onset_detect(onset_envelope=envelope, sr=MUSIC_SR, hop_length=HOP,
                                        units="frames")
    return np.asarray(frames, dtype=np.int64)


def beat_track_frames(samples, start_bpm=None, envelope=None) -> np.ndarray:
    """Beat frames (int64) from librosa.beat.beat_track (tightness 100; start_bpm default 120)."""
    librosa = import_librosa()

    envelope = onset_envelope(samples) if envelope is None else envelope
    _, frames = librosa.beat.beat_track(onset_envelope=envelope, sr=MUSIC_SR, hop_length=HOP,
                                        start_bpm=float(start_bpm or DEFAULT_START_BPM),
                                        tightness=BEAT_TIGHTNESS, units="frames")
    return np.asarray(frames, dtype=np.int64)


def librosa_default_beats(path, fps: float = motion.FPS, max_seconds: float | None = None) -> np.ndarray:
    """A second beat detector beside the protocols' (beat_track_frames): librosa's default
    `librosa.beat.beat_track` (hop 512, start_bpm 120, tightness 100) on the file read as
    `librosa.load` reads it by default (mono at LIBROSA_DEFAULT_SR = 22050 Hz), its beat times
    placed at round(t * fps) -> int64 frame indices at `fps`, ascending and unique. Only the
    first `max_seconds` when given.

    Raises DataError naming the file when it is missing, undecodable, empty, cut short or
    non-finite.
    """
    librosa = import_librosa()

    samples, native_sr = _decoded(path, max_seconds)
    samples = librosa.to_mono(samples)
    if native_sr != LIBROSA_DEFAULT_SR:  # librosa.load's own resampling (its default res_type)
        samples = librosa.resample(samples, orig_sr=native_sr, target_sr=LIBROSA_DEFAULT_SR)
    _, frames = librosa.beat.beat_track(y=samples, sr=LIBROSA_DEFAULT_SR)
    times = librosa.frames_to_time(np.asarray(frames), sr=LIBROSA_DEFAULT_SR)
    return np.unique(np.round(np.asarray(times) * fps).astype(np.int64))


def frames_to_next_beat(beat_frames, num_frames: int, cap: int = motion.BEAT_CAP) -> np.ndarray:
    """(num_frames,) int32: b_t = (first beat >= t) - t, capped at `cap` (also where no beat follows)."""
    beats = np.unique(np.asarray(beat_frames, dtype=np.int64))
    t = np.arange(num_frames)
    following = np.searchsorted(beats, t, side="left")
    padded = np.concatenate([beats, [np.iinfo(np.int64).max // 2]])
    return np.minimum(padded[following] - t, cap).astype(np.int32)


def start_bpm_for(path) -> float | None:
    """The AIST Dance DB tempo when the file is named after a music id (mBR0.wav), else None."""
    try:
        return aist.music_tempo(pathlib.Path(path).stem)
    except DataError:
        return None


def check_beat_source(beat_source: str):
    """DataError unless `beat_source` is one of BEAT_SOURCES."""
    if beat_source not in BEAT_SOURCES:
        raise DataError(f"unknown beat source {beat_source!r} (choose from {', '.join(BEAT_SOURCES)})")


def _song_duration(path, fallback: float) -> float:
    """A song's duration from its header (no decoding), else `fallback`."""
    librosa = import_librosa()
    try:
        with warnings.catch_warnings(), _native_stderr_silenced():
            warnings.simplefilter("ignore")
            return float(librosa.get_duration(path=str(path)))
    except Exception:  # a format only the full decoder reads
        return fallback


def analyze_music(path, beat_source: str = "onset", beat_cap: int = motion.BEAT_CAP,
                  start_bpm=None, seconds: float | None = None) -> MusicAnalysis:
    """Load a music file and compute everything the model and the cache need.

    `beat_source` selects which events drive frames_to_next_beat: "onset" (the paper) or
    "beat_track" (the release). Both event lists are returned. start_bpm for beat_track
    defaults to the AIST++ tempo of the file's music id when its name is one. seconds: only
    the first `seconds` + ANALYSIS_CONTEXT_S of the song are decoded and analysed (a dance of
    that length needs no more; the whole song when it is shorter), so the features and events
    cover at least `seconds`; duration_s stays the whole song's. None: the whole song.
    """
    check_beat_source(beat_source)
    limit = None if seconds is None else float(seconds) + ANALYSIS_CONTEXT_S
    samples, sr = load_audio(path, max_seconds=limit)
    duration = len(samples) / sr
    if limit is not None and duration >= limit - 1.0 / sr:  # cut: the song may go on
        duration = max(duration, _song_duration(path, duration))
    features = music_features(samples)
    envelope = onset_envelope(samples)
    onsets = onset_frames(samples, envelope)
    beats = beat_track_frames(samples, start_bpm or start_bpm_for(path), envelope)
    events = onsets if beat_source == "onset" else beats
    return MusicAnalysis(features, onsets, beats,
                         frames_to_next_beat(events, len(features), beat_cap), duration)
