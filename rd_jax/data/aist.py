"""Reading and writing the AIST++ dataset layout (SPEC §1.1).

Layout: `<aist>/motions/<seq>.pkl`, `<aist>/splits/crossmodal_{train,val,test}.txt`,
`<aist>/ignore_list.txt` (also accepted in `splits/`), and music `<music_dir>/<music_id>.wav`.

Motion pickles are read with a restricted unpickler: it admits only numpy arrays (and the
numpy dtype / scalar reconstructors they need), numbers, strings, lists, tuples and dicts, so
a crafted `.pkl` cannot execute code (e.g. call `os.system`) while being loaded.
"""
from __future__ import annotations

import pathlib
import pickle
import re
import warnings
from typing import NamedTuple

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.errors import DataError, plural
from rd_jax.data import files, safe_pickle

GENRES = ("BR", "PO", "LO", "MH", "LH", "HO", "WA", "KR", "JS", "JB")
GENRE_NAMES = ("Break", "Pop", "Lock", "Middle Hip-hop", "LA-style Hip-hop", "House", "Waack",
               "Krump", "Street Jazz", "Ballet Jazz")
SOURCE_FPS = 60
SPLITS = ("train", "val", "test")
AUDIO_EXTENSIONS = (".wav", ".flac", ".ogg", ".mp3")


class SequenceName(NamedTuple):
    """The fields of an AIST++ name such as `gBR_sBM_cAll_d04_mBR0_ch01`."""
    genre: str         # "BR"
    situation: str     # "sBM" (basic) or "sFM" (advanced)
    camera: str        # "cAll"
    dancer: str        # "d04"
    music_id: str      # "mBR0"
    choreography: str  # "ch01"


_NAME_RE = re.compile(r"g([A-Z]{2})_(s[A-Za-z]+)_(c[A-Za-z0-9]+)_(d\d+)_(m[A-Z]{2}\d+)_(ch\d+)")
_MUSIC_RE = re.compile(r"m([A-Z]{2})(\d+)")


def genre_index(code: str) -> int:
    """Class index of a genre code ("BR" -> 0 ... "JB" -> 9)."""
    if code not in GENRES:
        raise DataError(f"unknown genre code {code!r} (known: {', '.join(GENRES)})")
    return GENRES.index(code)


def parse_sequence_name(name: str) -> SequenceName:
    """Split an AIST++ sequence name (a path or `.pkl` suffix is tolerated) into its fields."""
    stem = pathlib.Path(str(name).strip()).name
    stem = stem[:-4] if stem.endswith(".pkl") else stem
    match = _NAME_RE.fullmatch(stem)
    if match is None:
        raise DataError(f"{name!r} is not an AIST++ sequence name like gBR_sBM_cAll_d04_mBR0_ch01")
    parsed = SequenceName(*match.groups())
    genre_index(parsed.genre)
    music_genre(parsed.music_id)
    return parsed


def music_genre(music_id: str) -> str:
    """Genre code of a music id ("mHO5" -> "HO")."""
    match = _MUSIC_RE.fullmatch(music_id)
    if match is None:
        raise DataError(f"{music_id!r} is not an AIST++ music id like mBR0")
    genre_index(match.group(1))
    return match.group(1)


def music_file_genre(path) -> str | None:
    """The genre of a music file named after an AIST++ music id (mBR0.wav -> "BR"), else None."""
    try:
        return music_genre(pathlib.Path(path).stem)
    except DataError:
        return None


def parse_style(text: str) -> str:
    """A genre code or name (case-insensitive) -> the code; DataError for anything else."""
    wanted = text.strip().lower()
    for code, name in zip(GENRES, GENRE_NAMES):
        if wanted in (code.lower(), name.lower()):
            return code
    raise DataError(f"unknown style {text!r}; known: "
                    + ", ".join(f"{code} ({name})" for code, name in zip(GENRES, GENRE_NAMES)))


def music_tempo(music_id: str) -> float:
    """Tempo in BPM of an AIST Dance DB piece: 80 + 10 d, House 110 + 5 d (d = music index)."""
    genre = music_genre(music_id)
    index = int(_MUSIC_RE.fullmatch(music_id).group(2))
    return float(110 + 5 * index) if genre == "HO" else float(80 + 10 * index)


# --- restricted unpickling -------------------------------------------------------------------

# (module, name) pairs a numpy-array pickle needs; everything else is refused.
_ALLOWED_GLOBALS = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    # protocol-2 pickles encode the raw array bytes with _codecs.encode(str, "latin1")
    ("_codecs", "encode"),
}


def load_motion_pkl(path) -> dict:
    """Load an AIST++ motion pickle safely (restricted unpickler, see the module docstring).

    Returns the stored dict unchanged (keys such as `smpl_poses`, `smpl_trans`,
    `smpl_scaling`). Raises DataError naming the file when it is missing, unreadable, refused
    or not a dict.
    """
    path = pathlib.Path(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise DataError(f"{path}: cannot read motion file ({error.strerror or error})") from None
    try:
        obj = safe_pickle.restricted_loads(data, dict.fromkeys(_ALLOWED_GLOBALS), encoding="latin1")
    except safe_pickle.RefusedGlobal as error:
        raise DataError(f"{path}: not a safe AIST++ motion pickle ({error})") from None
    except Exception as error:  # truncated or garbage bytes raise many different types
        raise DataError(f"{path}: unreadable pickle ({type(error).__name__}: {error})") from None
    if not isinstance(obj, dict):
        raise DataError(f"{path}: expected a dict of arrays, found {type(obj).__name__}")
    return obj


def write_motion_pkl(path, smpl_poses, smpl_trans, smpl_scaling=1.0, fps=None) -> None:
    """Write an AIST++-style motion pickle atomically.

    Args:
      smpl_poses: (N, 72) axis-angle; smpl_trans: (N, 3) world translation in metres.
      smpl_scaling: stored as (1,); the file holds `smpl_trans * smpl_scaling` like AIST++.
      fps: if given, stored as an "fps" entry (AIST++ files have none and are 60 fps).
    """
    poses = np.asarray(smpl_poses, dtype=np.float32)
    trans = np.asarray(smpl_trans, dtype=np.float64)
    if poses.ndim != 2 or poses.shape[1] != 72 or trans.shape != (poses.shape[0], 3):
        raise DataError(f"{path}: need smpl_poses (N, 72) and smpl_trans (N, 3), "
                        f"got {poses.shape} and {trans.shape}")
    record = {
        "smpl_poses": poses,
        "smpl_trans": (trans * float(smpl_scaling)).astype(np.float32),
        "smpl_scaling": np.array([smpl_scaling], dtype=np.float32),
        "smpl_loss": np.float32(0.0),
    }
    if fps is not None:
        record["fps"] = int(fps)
    with files.atomic_open(path) as handle:
        pickle.dump(record, handle, protocol=4)


class SmplMotion(NamedTuple):
    poses: np.ndarray        # (N, 72) float32 axis-angle
    translation: np.ndarray  # (N, 3) float32 world translation, metres (trans / scaling)
    fps: int


def read_smpl_motion(path_or_dict, source: str | None = None) -> SmplMotion:
    """Validated SMPL poses and world translation (`smpl_trans / smpl_scaling`) of a motion.

    Raises DataError naming the file for missing keys, wrong shapes, non-finite values or a
    non-positive scaling.
    """
    if isinstance(path_or_dict, dict):
        record, where = path_or_dict, source or "<motion dict>"
    else:
        record, where = load_motion_pkl(path_or_dict), str(path_or_dict)
    missing = [key for key in ("smpl_poses", "smpl_trans") if key not in record]
    if missing:
        raise DataError(f"{where}: {plural(len(missing), 'missing key')}: {', '.join(missing)} "
                        f"(found: {', '.join(map(str, record)) or 'none'})")
    poses = np.asarray(record["smpl_poses"])
    trans = np.asarray(record["smpl_trans"])
    scaling = np.asarray(record.get("smpl_scaling", 1.0), dtype=np.float64).reshape(-1)
    if poses.ndim != 2 or poses.shape[1] != 72 or poses.shape[0] == 0:
        raise DataError(f"{where}: smpl_poses must have shape (N, 72) with N > 0, got {poses.shape}")
    if trans.shape != (poses.shape[0], 3):
        raise DataError(f"{where}: smpl_trans must have shape ({poses.shape[0]}, 3), got {trans.shape}")
    if scaling.size != 1 or not np.isfinite(scaling[0]) or scaling[0] <= 0:
        raise DataError(f"{where}: smpl_scaling must be one positive number, got {scaling.tolist()}")
    for key, value in (("smpl_poses", poses), ("smpl_trans", trans)):
        if not np.issubdtype(value.dtype, np.number):
            raise DataError(f"{where}: {key} is not numeric (dtype {value.dtype})")
        if np.iscomplexobj(value):
            raise DataError(f"{where}: {key} is complex (dtype {value.dtype}); motion holds real numbers")
        bad = ~np.isfinite(value)
        if bad.any():
            frame = int(np.argwhere(bad)[0, 0])
            raise DataError(f"{where}: {key} has NaN/inf values (first at frame {frame})")
    fps = int(record.get("fps", SOURCE_FPS))
    if fps <= 0 or fps % motion.FPS:
        raise DataError(f"{where}: fps must be a positive multiple of {motion.FPS}, got {fps}")
    return SmplMotion(poses.astype(np.float32),
                      (trans.astype(np.float64) / scaling[0]).astype(np.float32), fps)


def smpl_to_frames(poses, translation, dtype=np.float32) -> np.ndarray:
    """(N, 72) axis-angle + (N, 3) translation -> (N, 219) frame vectors computed in `dtype`
    (no resampling): the training cache is float32, the motion-file reader float64."""
    rotations = skeleton.axis_angle_to_matrix(np.asarray(poses, dtype).reshape(-1, 24, 3))
    return motion.pack_frames(np.asarray(translation, dtype), rotations).astype(dtype)


def motion_pkl_to_frames(path_or_dict) -> np.ndarray:
    """AIST++ motion (path or loaded dict) -> (T20, 219) float32 frames at 20 fps.

    60 fps sources are decimated by taking every third frame (frame 3i -> i), so
    T20 = ceil(N / 3); a file carrying an "fps" entry is decimated by fps / 20.
    """
    smpl = read_smpl_motion(path_or_dict)
    step = smpl.fps // motion.FPS
    return smpl_to_frames(smpl.poses[::step], smpl.translation[::step])


# --- splits, ignore list, music files --------------------------------------------------------

def _read_name_list(path: pathlib.Path) -> list[str]:
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise DataError(f"{path}: cannot read ({error.strerror or error})") from None
    return [line.strip() for line in lines if line.strip()]


def split_file_name(split: str) -> str:
    """The file of a crossmodal split in `<aist>/splits/`."""
    return f"crossmodal_{split}.txt"


def read_split(aist_dir, split: str) -> list[str]:
    """Sequence names of `splits/crossmodal_<split>.txt` (split in train/val/test), stripped."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r} (known: {', '.join(SPLITS)})")
    return _read_name_list(pathlib.Path(aist_dir) / "splits" / split_file_name(split))


def read_splits(aist_dir) -> dict[str, str]:
    """name -> split for every name listed in the crossmodal split files, in file order (train,
    val, test). A name listed in several files belongs to the last of them, with a warning
    naming it and the files."""
    listed = {}
    for split in SPLITS:
        for name in dict.fromkeys(read_split(aist_dir, split)):
            listed.setdefault(name, []).append(split)
    repeated = {name: splits for name, splits in listed.items() if len(splits) > 1}
    if repeated:
        warnings.warn(f"{plural(len(repeated), 'sequence')} listed in more than one split file of "
                      f"{pathlib.Path(aist_dir) / 'splits'}, each kept in the last: " + "; ".join(
                          f"{name} ({' and '.join(map(split_file_name, splits))}: {splits[-1]})"
                          for name, splits in repeated.items()))
    return {name: splits[-1] for name, splits in listed.items()}


def ignore_list_path(aist_dir) -> pathlib.Path | None:
    """`<aist>/ignore_list.txt`, else `<aist>/splits/ignore_list.txt`, else None."""
    for candidate in (pathlib.Path(aist_dir) / "ignore_list.txt",
                      pathlib.Path(aist_dir) / "splits" / "ignore_list.txt"):
        if candidate.is_file():
            return candidate
    return None


def read_ignore_list(aist_dir) -> set[str]:
    """Names in the ignore list (whitespace stripped; AIST++ has a trailing space on one line)."""
    path = ignore_list_path(aist_dir)
    return set(_read_name_list(path)) if path is not None else set()


def list_motion_files(aist_dir) -> list[pathlib.Path]:
    """Sorted `<aist>/motions/*.pkl`; DataError when the folder is missing or empty."""
    folder = pathlib.Path(aist_dir) / "motions"
    if not folder.is_dir():
        raise DataError(f"{folder}: no such directory (expected the AIST++ motions/*.pkl)")
    files = sorted(folder.glob("*.pkl"))
    if not files:
        raise DataError(f"{folder}: contains no .pkl motion files")
    return files


def find_music_file(music_dir, music_id: str) -> pathlib.Path:
    """`<music_dir>/<music_id>.<wav|flac|ogg|mp3>`; DataError naming what was looked for."""
    for extension in AUDIO_EXTENSIONS:
        candidate = pathlib.Path(music_dir) / f"{music_id}{extension}"
        if candidate.is_file():
            return candidate
    raise DataError(f"{pathlib.Path(music_dir) / music_id}.wav: music file not found "
                    f"(also tried {', '.join(AUDIO_EXTENSIONS[1:])})")
