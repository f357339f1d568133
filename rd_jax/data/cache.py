"""The preprocessed training cache: layout, atomic array files, and `load_cache`.

Layout of a cache directory (written by `python -m rd_jax preprocess`):

    index.json              settings, one entry per sequence and per music piece (split,
                            genre, lengths, too-short flag), the ignored names, and the
                            feature statistics of the training split
    motions/<name>.npz      frames (T, 221) float32 at 20 fps (contacts included),
                            motion_beats (T,) bool, settings (JSON string)
    music/<music_id>.npz    features (T, 32) float32, onset_frames, beat_frames (int64),
                            duration_s, settings (JSON string)

Every file is written to a temporary name and moved into place, so a file that exists under
its final name is complete; `is_complete` additionally checks its contents and settings.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from rd_jax import motion
from rd_jax.data import aist, files, music
from rd_jax.errors import DataError

INDEX_NAME = "index.json"
CACHE_VERSION = 1
MOTION_KEYS = ("frames", "motion_beats", "settings")
MUSIC_KEYS = ("features", "onset_frames", "beat_frames", "duration_s", "settings")
# A training window (input + targets) plus one frame so that a start position exists with room
# to spare; shorter sequences stay in the index, flagged.
MIN_SEQUENCE_FRAMES = motion.WINDOW + motion.PREDICT + 1
STD_FLOOR = 1e-6


@dataclasses.dataclass(frozen=True)
class SequenceRecord:
    name: str
    split: str                       # "train", "val", "test" or "none" (in no crossmodal split)
    genre: str
    genre_index: int
    music_id: str
    frames: np.ndarray               # (T, 221) float32, 20 fps
    motion_beats: np.ndarray         # (T,) bool
    frames_to_next_beat: np.ndarray  # (T,) int32, from motion_beats, capped
    too_short: bool


@dataclasses.dataclass(frozen=True)
class MusicRecord:
    music_id: str
    genre: str
    genre_index: int
    features: np.ndarray             # (T, 32) float32, 20 fps
    frames_to_next_beat: np.ndarray  # (T,) int32, from the index's beat source, capped
    onset_frames: np.ndarray         # (K,) int64
    beat_frames: np.ndarray          # (M,) int64, librosa beat_track
    duration_s: float


@dataclasses.dataclass(frozen=True)
class Dataset:
    sequences: list                  # [SequenceRecord], index order
    music: dict                      # music_id -> MusicRecord
    stats: dict                      # motion_mean/std (221,), music_mean/std (32,) float32
    info: dict                       # the index's settings (fps, beat source, cap, ...)

    def split(self, name: str) -> list:
        """The sequences of one split, in index order (too-short ones included, flagged)."""
        return [record for record in self.sequences if record.split == name]


def atomic_savez(path, **arrays) -> None:
    """np.savez to a temporary file in the same directory, then os.replace onto `path`."""
    with files.atomic_open(path) as handle:
        np.savez(handle, **arrays)


def is_complete(path, keys, settings: dict) -> bool:
    """True if `path` is a readable npz holding `keys` and written with these settings."""
    try:
        with np.load(path) as stored:
            if not set(keys) <= set(stored.files):
                return False
            for key in keys:
                stored[key]  # decompresses/reads every member: catches truncated files
            return json.loads(str(stored["settings"])) == settings
    except Exception:  # missing, truncated or garbage files all mean "redo"
        return False


def _read_index(directory: pathlib.Path) -> dict:
    path = directory / INDEX_NAME
    try:
        index = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: not found (run `python -m rd_jax preprocess` first)") from None
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: unreadable cache index ({error})") from None
    if index.get("version") != CACHE_VERSION:
        raise DataError(f"{path}: cache version {index.get('version')} is not {CACHE_VERSION}; "
                        "re-run preprocess")
    return index


def _load_arrays(path: pathlib.Path, keys) -> dict:
    try:
        with np.load(path) as stored:
            return {key: stored[key] for key in keys}
    except Exception as error:
        raise DataError(f"{path}: unreadable cache file ({type(error).__name__}: {error})") from None


def load_cache(directory, beat_cap: int = motion.BEAT_CAP) -> Dataset:
    """Read a cache written by preprocess. `beat_cap` caps every frames-to-next-beat array."""
    directory = pathlib.Path(directory)
    index = _read_index(directory)
    musics = {}
    for entry in index["music"]:
        arrays = _load_arrays(directory / entry["file"], MUSIC_KEYS)
        use_onsets = index["settings"]["beat_source"] == "onset"
        events = arrays["onset_frames"] if use_onsets else arrays["beat_frames"]
        features = arrays["features"].astype(np.float32)
        musics[entry["music_id"]] = MusicRecord(
            entry["music_id"], entry["genre"], entry["genre_index"], features,
            music.frames_to_next_beat(events, len(features), beat_cap),
            arrays["onset_frames"], arrays["beat_frames"], float(arrays["duration_s"]))
    sequences = []
    for entry in index["sequences"]:
        arrays = _load_arrays(directory / entry["file"], ("frames", "motion_beats"))
        frames = arrays["frames"].astype(np.float32)
        if frames.ndim != 2 or frames.shape[1] != motion.FRAME_DIM:
            raise DataError(f"{directory / entry['file']}: frames have shape {frames.shape}, "
                            f"expected (T, {motion.FRAME_DIM})")
        beats = arrays["motion_beats"].astype(bool)
        sequences.append(SequenceRecord(
            entry["name"], entry["split"], entry["genre"], entry["genre_index"], entry["music_id"],
            frames, beats, music.frames_to_next_beat(np.flatnonzero(beats), len(frames), beat_cap),
            bool(entry["too_short"])))
    stats = {key: np.asarray(value, dtype=np.float32) for key, value in index["stats"].items()}
    info = dict(index["settings"], fps=index["fps"], beat_cap=beat_cap, ignored=index["ignored"])
    return Dataset(sequences, musics, stats, info)


def feature_statistics(frames_list, music_list) -> dict:
    """Per-dimension mean and population std (floored at 1e-6) of stacked frames / features."""
    def moments(arrays, dim):
        if not arrays:
            return np.zeros(dim), np.ones(dim)
        stacked = np.concatenate(arrays).astype(np.float64)
        return stacked.mean(axis=0), np.maximum(stacked.std(axis=0), STD_FLOOR)

    motion_mean, motion_std = moments(frames_list, motion.FRAME_DIM)
    music_mean, music_std = moments(music_list, music.FEATURE_DIM)
    return {"motion_mean": motion_mean.tolist(), "motion_std": motion_std.tolist(),
            "music_mean": music_mean.tolist(), "music_std": music_std.tolist()}


def sequence_entry(name: str, split: str, num_frames: int) -> dict:
    parsed = aist.parse_sequence_name(name)
    return {"name": name, "split": split, "genre": parsed.genre,
            "genre_index": aist.genre_index(parsed.genre), "music_id": parsed.music_id,
            "num_frames": int(num_frames), "too_short": bool(num_frames < MIN_SEQUENCE_FRAMES),
            "file": f"motions/{name}.npz"}


def music_entry(music_id: str, num_frames: int, duration_s: float) -> dict:
    genre = aist.music_genre(music_id)
    return {"music_id": music_id, "genre": genre, "genre_index": aist.genre_index(genre),
            "num_frames": int(num_frames), "duration_s": float(duration_s),
            "file": f"music/{music_id}.npz"}


def planned_dataset(sequences, music_durations) -> Dataset:
    """The Dataset a cache of data not yet written would give, at its lengths with zero
    contents: enough for a Sampler to say whether it would accept the data.

    sequences: (name, split, duration_s) per sequence; music_durations: music_id -> duration_s.
    Lengths are at the cache's 20 fps.
    """
    records = []
    for name, split, duration_s in sequences:
        num_frames = int(round(duration_s * motion.FPS))
        entry = sequence_entry(name, split, num_frames)
        records.append(SequenceRecord(name, split, entry["genre"], entry["genre_index"], entry["music_id"],
                                      np.zeros((num_frames, motion.FRAME_DIM), np.float32),
                                      np.zeros(num_frames, bool), np.zeros(num_frames, np.int32),
                                      entry["too_short"]))
    pieces = {}
    for music_id, duration_s in music_durations.items():
        num_frames = int(round(duration_s * motion.FPS))
        entry = music_entry(music_id, num_frames, duration_s)
        pieces[music_id] = MusicRecord(music_id, entry["genre"], entry["genre_index"],
                                       np.zeros((num_frames, music.FEATURE_DIM), np.float32),
                                       np.zeros(num_frames, np.int32), np.zeros(0, np.int64),
                                       np.zeros(0, np.int64), float(duration_s))
    return Dataset(records, pieces, stats={}, info={"beat_source": "onset"})
