"""Reading what the evaluation scores: motion files as joints, music as beat one-hots.

Motion files (one sequence each, read by rd_jax.export.motion_files), matched to music by the
AIST++ music id in their names:
- `.npy` (T, 24, 3): FK joints, y up, metres, already at the protocol's fps;
- `.npy` (T, 219) or (T, 221): our frame vectors at 20 fps (FK via rd_jax.motion);
- `.pkl`: an AIST++ motion (60 fps unless it has an "fps" entry), FK of its SMPL poses.
Music for a music id: `<music_id>.npy`, a beat one-hot at the protocol's fps (as the FACT and
Bailando caches store them), or an audio file beat-tracked like the training data.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib
import re
from typing import NamedTuple

import numpy as np

from rd_jax import motion
from rd_jax.data import aist, music
from rd_jax.data.files import atomic_open
from rd_jax.errors import UserError
from rd_jax.evaluation import features, protocols
from rd_jax.export.motion_files import read_motion

MOTION_EXTENSIONS = (".npy", ".pkl")
# bump when feature code changes, so cached GT features are recomputed
FEATURE_CACHE_VERSION = 1

_MUSIC_ID_RE = re.compile(r"(?:^|_)(m[A-Z]{2}\d+)(?:_|$)")


class GeneratedMotion(NamedTuple):
    """A dance held in memory instead of a file: its name (in messages, and its music id) and
    (T, 24, 3) joints at `fps`."""
    name: str
    joints: np.ndarray
    fps: float

    def __str__(self):
        return self.name


def list_motion_files(directory) -> list[pathlib.Path]:
    """Sorted .npy / .pkl files of a directory; UserError if it is missing or has none."""
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise UserError(f"{directory}: no such directory")
    files = sorted(p for p in directory.iterdir() if p.is_file() and p.suffix in MOTION_EXTENSIONS)
    if not files:
        raise UserError(f"{directory}: contains no .npy or .pkl motion files")
    return files


def music_id_of(path) -> str:
    """The AIST++ music id in a file name ("gBR_sFM_cAll_d04_mBR0_ch01.pkl" -> "mBR0")."""
    match = _MUSIC_ID_RE.search(pathlib.Path(str(path)).stem)
    if match is None:
        raise UserError(f"{path}: no AIST++ music id (like mBR0) in the file name")
    music_id = match.group(1)
    aist.music_genre(music_id)  # unknown genre codes raise here
    return music_id


def genre_of(path) -> int:
    """Genre index of the music a file is named after."""
    return aist.genre_index(aist.music_genre(music_id_of(path)))


def load_joints(path, fps, joints_fps=None) -> np.ndarray:
    """One motion file (rd_jax.export.motion_files) or GeneratedMotion as (T, 24, 3) float32
    joints at `fps`; UserError naming the file if bad.

    joints_fps: the rate of (T, 24, 3) .npy joint files (default `fps`); frame vectors are
    always 20 fps and .pkl files carry theirs.
    """
    if isinstance(path, GeneratedMotion):
        joints = motion.resample(path.joints, path.fps, fps)
    else:
        joints = _file_joints(path, fps, joints_fps)
    if len(joints) < 3:
        raise UserError(f"{path}: only {len(joints)} frames at {fps} fps; need at least 3")
    return np.asarray(joints, dtype=np.float32)


def _file_joints(path, fps, joints_fps) -> np.ndarray:
    source = read_motion(path, extensions=MOTION_EXTENSIONS)
    if source.joints is not None:
        joints, source_fps = source.joints, joints_fps or fps
    else:
        joints, source_fps = motion.frames_to_joints(source.pose), source.fps
    return motion.resample(joints, source_fps, fps)


def crop_for_scoring(path, joints, frame_range, zero_start) -> np.ndarray:
    """The frames a protocol scores; UserError if fewer than 3 remain."""
    cropped = protocols.crop(joints, frame_range, zero_start)
    if len(cropped) < 3:
        raise UserError(f"{path}: {len(joints)} frames leave {len(cropped)} to score in "
                        f"[{frame_range[0]}:{frame_range[1] or ''}]; need at least 3")
    return cropped


def sequence_features(path, joints, protocol, frame_range) -> np.ndarray:
    """[kinetic (72) ‖ manual (32)] float32 of one sequence's crop. -> (104,)."""
    cropped = crop_for_scoring(path, joints, frame_range, protocol.zero_start)
    result = features.motion_features(cropped, protocol.kinetic_variant)
    return np.concatenate([result["kinetic"], result["manual"]])


def default_cache_dir() -> pathlib.Path:
    root = os.environ.get("XDG_CACHE_HOME") or pathlib.Path.home() / ".cache"
    return pathlib.Path(root) / "rd_jax" / "eval_features"


def _cache_key(path, protocol, frame_range) -> str:
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
    settings = json.dumps({"version": FEATURE_CACHE_VERSION, "fps": protocol.fps,
                           "range": list(frame_range), "zero_start": protocol.zero_start,
                           "kinetic_variant": protocol.kinetic_variant, "suffix": pathlib.Path(path).suffix},
                          sort_keys=True)
    return hashlib.sha256((digest + settings).encode()).hexdigest()


def cached_sequence_features(paths, protocol, frame_ranges, cache_dir, progress=None) -> list[np.ndarray]:
    """Features of each file for each frame range, read from / written to `cache_dir`.

    Keyed by file content and every setting that changes the features (fps, range, zero start,
    kinetic variant). paths (N,) -> one (N, 104) float32 array per frame range.
    """
    cache_dir = None if cache_dir is None else pathlib.Path(cache_dir)
    if cache_dir is not None:
        try:
            cache_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise UserError(f"{cache_dir}: cannot create the feature cache ({error.strerror or error})") from None
    results = [[] for _ in frame_ranges]
    for path in (paths if progress is None else progress(paths)):
        joints = None
        for index, frame_range in enumerate(frame_ranges):
            entry = None if cache_dir is None else cache_dir / f"{_cache_key(path, protocol, frame_range)}.npy"
            if entry is not None and entry.is_file():
                results[index].append(np.load(entry, allow_pickle=False))
                continue
            joints = load_joints(path, protocol.fps) if joints is None else joints
            value = sequence_features(path, joints, protocol, frame_range)
            if entry is not None:
                with atomic_open(entry) as handle:
                    np.save(handle, value)
            results[index].append(value)
    return [np.stack(values) for values in results]


def beat_frames_to_onehot(beat_frames, num_frames) -> np.ndarray:
    """Beat frame indices -> (num_frames,) bool one-hot (beats past the end are dropped)."""
    beat_frames = np.asarray(beat_frames, dtype=np.int64)
    onehot = np.zeros(num_frames, dtype=bool)
    onehot[beat_frames[(beat_frames >= 0) & (beat_frames < num_frames)]] = True
    return onehot


def load_music_beats(music_dir, music_id, fps) -> np.ndarray:
    """Music-beat one-hot (T,) bool at `fps` for a music id.

    `<music_dir>/<music_id>.npy` is taken as a precomputed one-hot at `fps`; otherwise the audio
    is beat-tracked (librosa beat_track, sr 10240, hop 512 = 20 fps, start_bpm = the music id's
    tempo, tightness 100) and beat times are placed at round(t * fps).
    """
    music_dir = pathlib.Path(music_dir)
    precomputed = music_dir / f"{music_id}.npy"
    if precomputed.is_file():
        try:
            beats = np.load(precomputed, allow_pickle=False)
        except (OSError, ValueError) as error:
            raise UserError(f"{precomputed}: cannot read .npy ({error})") from None
        beats = np.squeeze(beats)
        if beats.ndim != 1 or not np.all(np.isin(beats, (0, 1))):
            raise UserError(f"{precomputed}: expected a 1-D 0/1 beat one-hot at {fps} fps, "
                            f"got shape {beats.shape}")
        return beats.astype(bool)
    return audio_beats(aist.find_music_file(music_dir, music_id), fps, aist.music_tempo(music_id))


def audio_beats(path, fps, start_bpm=None) -> np.ndarray:
    """Music-beat one-hot (T,) bool at `fps` of an audio file, beat-tracked as the protocols do
    (librosa beat_track, sr 10240, hop 512 = 20 fps, tightness 100; start_bpm default 120),
    beat times placed at round(t * fps)."""
    samples, _ = music.load_audio(path)
    beat_frames = music.beat_track_frames(samples, start_bpm=start_bpm)
    num_frames = int(np.ceil(len(samples) / music.MUSIC_SR * fps))
    return beat_frames_to_onehot(np.round(beat_frames * (fps / music.FPS)).astype(np.int64), num_frames)
