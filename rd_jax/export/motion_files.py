"""Reading motion files: the one reader behind `convert`, `evaluate` and generation's seed motion.

A motion file is one of
  .pkl  an AIST++ motion pickle (rd_jax.data.aist): SMPL poses, 60 fps unless it has an "fps"
        entry; read as frame vectors computed in float64
  .npy  (T, 219) or (T, 221) frame vectors at 20 fps (the contact channels are not read), or
        (T, 24, 3) FK joints in metres; a .npy cannot store its rate, so the joints files this
        project writes (write_joints) have a sidecar beside them, `<name>.json` for
        `<name>.npy` (`mBR0_joints.npy` -> `mBR0_joints.json`): {"fps": 20, "frames": T, ...}.
        A joints file without one has an unknown rate (MotionFile.fps None): the caller must
        be told it (evaluate's --joints-fps), it is never guessed here
  .bvh  the SMPL skeleton (rd_jax.export.bvh), at the rate its Frame Time gives
A .npy is recognised by its magic bytes whatever its name; any other file is a BVH when so
named and a pickle otherwise. rd_jax.motion.resample brings what it reads to another rate.
Every reader checks the values: real, finite numbers, and for frame vectors 3x3 blocks that
are rotation matrices (motion.check_rotation_blocks, also what a seed motion must pass).
"""
from __future__ import annotations

import json
import math
import pathlib
from typing import NamedTuple

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data import aist
from rd_jax.data.files import atomic_open, atomic_write_json
from rd_jax.errors import DataError
from rd_jax.export.bvh import read_bvh

FRAMES_SHAPES = f"(T, {motion.POSE_DIM}) or (T, {motion.FRAME_DIM})"
JOINTS_SHAPE = f"(T, {skeleton.NUM_JOINTS}, 3)"
SIDECAR_SUFFIX = ".json"
SIDECAR_FORMAT = "rd_jax joints"


class MotionFile(NamedTuple):
    path: pathlib.Path
    pose: np.ndarray | None    # (T, 219) float64 root + rotations; None for a joints file
    joints: np.ndarray | None  # (T, 24, 3) joints as stored in a joints file; None otherwise
    fps: float | None          # the motion's rate; for a joints file its sidecar's, None without one
    source: str                # "pkl", "npy" or "bvh"


def _is_npy(path: pathlib.Path) -> bool:
    with open(path, "rb") as handle:
        return handle.read(6) == b"\x93NUMPY"


def joints_sidecar(path) -> pathlib.Path:
    """Where the rate of joints file `path` is stored: `<name>.json` beside `<name>.npy`."""
    path = pathlib.Path(path)
    return path.with_name((path.name[:-4] if path.name.endswith(".npy") else path.name) + SIDECAR_SUFFIX)


def write_joints(path, joints, fps: float) -> pathlib.Path:
    """(T, 24, 3) joints as a float32 .npy at `path`, and their rate in its sidecar
    (joints_sidecar), each written atomically, the .npy first."""
    joints = np.asarray(joints, dtype=np.float32)
    if not (math.isfinite(fps) and fps > 0):
        raise DataError(f"{path}: fps must be positive, got {fps}")
    with atomic_open(path) as handle:
        np.save(handle, joints)
    atomic_write_json(joints_sidecar(path), {
        "format": SIDECAR_FORMAT, "fps": float(fps) if not float(fps).is_integer() else int(fps),
        "frames": int(len(joints)), "joints": int(joints.shape[1]), "units": "m", "up": "y",
        "file": pathlib.Path(path).name})
    return pathlib.Path(path)


def joints_rate(path, num_frames: int) -> float | None:
    """The rate the sidecar of joints file `path` stores, None when there is no sidecar.
    DataError naming the sidecar when it is malformed or describes another number of frames."""
    sidecar = joints_sidecar(path)
    if not sidecar.is_file():
        return None
    try:
        record = json.loads(sidecar.read_text())
        fps = record["fps"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise DataError(f"{sidecar}: unreadable rate of {pathlib.Path(path).name} "
                        f"({type(error).__name__}: {error}); fix or delete it") from None
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (math.isfinite(fps) and fps > 0):
        raise DataError(f"{sidecar}: fps must be a positive number, got {fps!r}")
    frames = record.get("frames")
    if frames is not None and frames != num_frames:
        raise DataError(f"{sidecar} describes {frames} frames but {pathlib.Path(path).name} holds {num_frames}: "
                        "the sidecar belongs to another file; delete it (and give the rate with --joints-fps)")
    return float(fps)


def npy_shape(path) -> tuple | None:
    """The array shape a .npy file's header announces (None: not a readable .npy), without
    reading its data."""
    try:
        with open(path, "rb") as handle:
            version = np.lib.format.read_magic(handle)
            read_header = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                           else np.lib.format.read_array_header_2_0)
            shape, _, _ = read_header(handle)
        return tuple(shape)
    except Exception:  # not a .npy, truncated header: the full reader reports it
        return None


def is_joints_file(path) -> bool:
    """Whether `path` is a .npy of (T, 24, 3) joints (by its header)."""
    shape = npy_shape(path)
    return shape is not None and len(shape) == 3 and shape[1:] == (skeleton.NUM_JOINTS, 3)


def rate_unknown(path) -> bool:
    """A joints .npy with no sidecar: a file whose rate must be given (never guessed)."""
    return is_joints_file(path) and not joints_sidecar(path).is_file()


def check_motion_array(array, name, allow_joints: bool = True) -> np.ndarray:
    """A frame-vector (or, with allow_joints, joints) array as read from a file or given by a
    caller: DataError naming `name` for another shape, no frames, values that are not real
    finite numbers, or frame vectors whose blocks are not rotations (motion.check_rotation_blocks)."""
    array = np.asarray(array)
    is_joints = array.ndim == 3 and array.shape[1:] == (skeleton.NUM_JOINTS, 3)
    is_frames = array.ndim == 2 and array.shape[1] in (motion.POSE_DIM, motion.FRAME_DIM)
    if not (is_frames or (allow_joints and is_joints)):
        expected = f"{motion.FPS} fps frame vectors {FRAMES_SHAPES}"
        if allow_joints:
            expected = f"joints {JOINTS_SHAPE} or {expected}"
        raise DataError(f"{name}: expected {expected}, got shape {array.shape}")
    if len(array) == 0:
        raise DataError(f"{name}: contains no frames")
    if not np.issubdtype(array.dtype, np.number):
        raise DataError(f"{name}: values are not numeric (dtype {array.dtype})")
    if np.iscomplexobj(array):
        raise DataError(f"{name}: values are complex (dtype {array.dtype}); motion holds real numbers")
    bad = ~np.isfinite(array)
    if bad.any():
        raise DataError(f"{name}: values must be finite (NaN/inf at frame {int(np.argwhere(bad)[0, 0])})")
    if is_frames:
        motion.check_rotation_blocks(name, array)
    return array


def read_motion(path, *, allow_joints: bool = True, extensions=None, what: str = "motion file") -> MotionFile:
    """Read and check one motion file (see the module docstring).

    allow_joints: accept (T, 24, 3) joint files (they carry no rotations). extensions: the
    suffixes the caller accepts (None: any name). what: how the file is called in the message
    for a refused suffix. Raises DataError (ExportError for a BVH) naming the file.
    """
    path = pathlib.Path(path)
    if extensions is not None and path.suffix not in extensions:
        raise DataError(f"{path}: unsupported {what} (use {', '.join(extensions)})")
    if path.is_dir():
        raise DataError(f"{path}: is a directory, not a {what}")
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    if _is_npy(path):
        try:
            array = np.load(path, allow_pickle=False)
        except Exception as error:  # truncated or foreign files raise many types
            raise DataError(f"{path}: unreadable .npy ({type(error).__name__}: {error})") from None
        array = check_motion_array(array, path, allow_joints)
        if array.ndim == 3:
            return MotionFile(path, None, array, joints_rate(path, len(array)), "npy")
        return MotionFile(path, array[:, :motion.POSE_DIM].astype(np.float64), None, float(motion.FPS), "npy")
    if path.suffix == ".bvh":
        pose, fps = read_bvh(path)
        return MotionFile(path, pose.astype(np.float64), None, fps, "bvh")  # its reader checks its values
    smpl = aist.read_smpl_motion(path)
    return MotionFile(path, aist.smpl_to_frames(smpl.poses, smpl.translation, np.float64), None, smpl.fps, "pkl")
