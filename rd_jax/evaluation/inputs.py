"""Reading what the evaluation scores: motion files as joints, music as beat one-hots.

Motion files (one sequence each, read by rd_jax.export.motion_files), matched to music by the
AIST++ music id in their names:
- `.npy` (T, 24, 3): FK joints, y up, metres, at the rate of their sidecar `NAME.json` (what
  `generate`, `save` and `convert` write beside them); a joints file without one is read at
  the rate the caller gives (`joints_fps`: evaluate's --joints-fps / --gt-joints-fps), else at
  the protocol's fps with a warning naming the flag (scoring.evaluate);
- `.npy` (T, 219) or (T, 221): our frame vectors at 20 fps (FK via rd_jax.motion);
- `.pkl`: an AIST++ motion (60 fps unless it has an "fps" entry), FK of its SMPL poses;
- `.bvh`: the SMPL skeleton as `generate` writes it, at its Frame Time's rate.
A folder counts each dance once: files named as `generate` names one dance's formats
(NAME.npy, NAME.pkl, NAME.bvh, NAME_joints.npy) are one dance, scored from one of them (see
one_file_per_dance).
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
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import features, protocols
from rd_jax.export import motion_files
from rd_jax.export.motion_files import read_motion
from rd_jax.export.outputs import FORMAT_SUFFIXES

MOTION_EXTENSIONS = (".npy", ".pkl", ".bvh")
# Which file of a dance saved in several formats is scored, best first: frame vectors (full
# rotations at their known 20 fps), the AIST++ pickle (stores its fps; axis-angle), the BVH
# (Euler angles in text), joints (their rate in a sidecar, or given as joints_fps).
DANCE_FORMAT_PREFERENCE = ("npy", "pkl", "bvh", "joints")
# Two files of one dance must hold the same joints to this (metres): the formats `generate`
# writes agree to float32 rounding (about 2e-7 m).
SAME_DANCE_TOLERANCE_M = 1e-3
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
    """Sorted .npy / .pkl / .bvh files of a directory; UserError if it is missing, a file, or
    has none."""
    directory = pathlib.Path(directory)
    if directory.is_file():
        raise UserError(f"{directory}: is a file, not a directory of motion files (put it in a folder "
                        "with the other dances: FID and Dist compare sets)")
    if not directory.is_dir():
        raise UserError(f"{directory}: no such directory")
    files = sorted(p for p in directory.iterdir() if p.is_file() and p.suffix in MOTION_EXTENSIONS)
    if not files:
        raise UserError(f"{directory}: contains no .npy, .pkl or .bvh motion files")
    return files


class DanceFiles(NamedTuple):
    """The files of a folder, one per dance, and the other files of the same dances."""
    files: list       # [pathlib.Path] sorted, one per dance: the ones scored
    unscored: list    # [pathlib.Path] sorted: other formats of those dances


def dance_name(path) -> tuple[str, str]:
    """(dance, format) of a motion file name, as rd_jax.export.outputs names them:
    "mBR0_joints.npy" -> ("mBR0", "joints"), "mBR0.npy" -> ("mBR0", "npy")."""
    name, joints_suffix = pathlib.Path(path).name, FORMAT_SUFFIXES["joints"]
    if name.endswith(joints_suffix) and len(name) > len(joints_suffix):
        return name[:-len(joints_suffix)], "joints"
    return pathlib.Path(path).stem, pathlib.Path(path).suffix[1:]


def one_file_per_dance(files, fps, joints_fps=None) -> DanceFiles:
    """Group motion files by dance (dance_name) and keep one file of each, the first format of
    DANCE_FORMAT_PREFERENCE. The other files of a dance are loaded as load_joints does (at `fps`,
    joint files at `joints_fps`) and must hold the same joints: UserError naming both files
    when they differ in length or by more than SAME_DANCE_TOLERANCE_M."""
    by_dance = {}
    for path in files:
        dance, file_format = dance_name(path)
        by_dance.setdefault(dance, []).append((DANCE_FORMAT_PREFERENCE.index(file_format), pathlib.Path(path)))
    kept, unscored = [], []
    for dance, candidates in by_dance.items():
        candidates.sort()
        scored = candidates[0][1]
        if len(candidates) > 1:
            reference = load_joints(scored, fps, joints_fps)
            for _, other in candidates[1:]:
                _check_same_dance(dance, scored, reference, other, load_joints(other, fps, joints_fps), fps)
                unscored.append(other)
        kept.append(scored)
    return DanceFiles(sorted(kept), sorted(unscored))


def _check_same_dance(dance, path, joints, other_path, other_joints, fps):
    """UserError unless two files of `dance` hold the same (T, 24, 3) joints at `fps`."""
    clash = f"{path} and {other_path} are two files of dance {dance} but hold different motions"
    advice = "; keep one of them in the folder, or rename one"
    if len(joints) != len(other_joints):
        unknown = [str(p) for p in (path, other_path) if motion_files.rate_unknown(p)]
        rate = (f" ({' and '.join(unknown)} store{'s' if len(unknown) == 1 else ''} no frame rate (no "
                f"{motion_files.joints_sidecar(unknown[0]).name} beside it): joint files without one are read "
                "at --joints-fps, default the protocol's fps; files of rd_jax generate from before the "
                "sidecar are 20 fps: --joints-fps 20)" if unknown else "")
        raise UserError(f"{clash}: {len(joints)} vs {len(other_joints)} frames at {fps} fps{rate}{advice}")
    error = np.abs(joints - other_joints)
    if error.max() > SAME_DANCE_TOLERANCE_M:
        frame = int(np.unravel_index(np.argmax(error), error.shape)[0])
        raise UserError(f"{clash}: joints differ by up to {error.max():.3g} m (frame {frame}; "
                        f"tolerance {SAME_DANCE_TOLERANCE_M:g} m){advice}")


def dances_in(directory, fps, joints_fps=None) -> DanceFiles:
    """The motion files of a directory, one per dance (list_motion_files, one_file_per_dance)."""
    return one_file_per_dance(list_motion_files(directory), fps, joints_fps)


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

    joints_fps: the rate of (T, 24, 3) .npy joint files without a sidecar (default `fps`;
    scoring.evaluate warns about those); frame vectors are always 20 fps, .pkl and .bvh files
    and the sidecars of joint files carry theirs (UserError when joints_fps contradicts one).
    """
    if isinstance(path, GeneratedMotion):
        joints = motion.resample(path.joints, path.fps, fps)
    else:
        joints = _file_joints(path, fps, joints_fps)
    if len(joints) < 3:
        raise UserError(f"{path}: only {plural(len(joints), 'frame')} at {fps} fps; need at least 3")
    return np.asarray(joints, dtype=np.float32)


def _file_joints(path, fps, joints_fps) -> np.ndarray:
    source = read_motion(path, extensions=MOTION_EXTENSIONS)
    if source.joints is not None:
        if source.fps is not None and joints_fps is not None and source.fps != joints_fps:
            raise UserError(f"{path}: its sidecar {motion_files.joints_sidecar(path).name} says {source.fps:g} fps "
                            f"but --joints-fps {joints_fps:g} was given; drop the flag (it is for joint files "
                            "without a sidecar) or delete the sidecar")
        joints, source_fps = source.joints, source.fps or joints_fps or fps
    else:
        joints, source_fps = motion.frames_to_joints(source.pose), source.fps
    return motion.resample(joints, source_fps, fps)


def crop_for_scoring(path, joints, frame_range, zero_start) -> np.ndarray:
    """The frames a protocol scores; UserError if fewer than 3 remain."""
    cropped = protocols.crop(joints, frame_range, zero_start)
    if len(cropped) < 3:
        raise UserError(f"{path}: {plural(len(joints), 'frame')} leave {len(cropped)} to score in "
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


def _cache_key(path, protocol, frame_range, joints_fps=None) -> str:
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
    settings = {"version": FEATURE_CACHE_VERSION, "fps": protocol.fps,
                "range": list(frame_range), "zero_start": protocol.zero_start,
                "kinetic_variant": protocol.kinetic_variant, "suffix": pathlib.Path(path).suffix}
    if motion_files.is_joints_file(path):  # (keys of the other files as before)
        sidecar = motion_files.joints_sidecar(path)
        settings["joints_rate"] = (hashlib.sha256(sidecar.read_bytes()).hexdigest() if sidecar.is_file()
                                   else joints_fps)
    settings = json.dumps(settings, sort_keys=True)
    return hashlib.sha256((digest + settings).encode()).hexdigest()


def unknown_rate_files(paths) -> list:
    """The joints files among `paths` that store no rate (no sidecar): read at a rate the caller
    must give."""
    return [path for path in paths if not isinstance(path, GeneratedMotion) and motion_files.rate_unknown(path)]


def cached_sequence_features(paths, protocol, frame_ranges, cache_dir, progress=None,
                             joints_fps=None) -> list[np.ndarray]:
    """Features of each file for each frame range, read from / written to `cache_dir`.

    Keyed by file content and every setting that changes the features (fps, range, zero start,
    kinetic variant, the rate of joint files without a sidecar and the sidecar's).
    paths (N,) -> one (N, 104) float32 array per frame range. joints_fps: see load_joints.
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
            entry = (None if cache_dir is None
                     else cache_dir / f"{_cache_key(path, protocol, frame_range, joints_fps)}.npy")
            if entry is not None and entry.is_file():
                results[index].append(np.load(entry, allow_pickle=False))
                continue
            joints = load_joints(path, protocol.fps, joints_fps) if joints is None else joints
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
