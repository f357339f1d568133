"""Reading motion files: the one reader behind `convert`, `evaluate` and generation's seed motion.

A motion file is one of
  .pkl  an AIST++ motion pickle (rd_jax.data.aist): SMPL poses, 60 fps unless it has an "fps"
        entry; read as frame vectors computed in float64
  .npy  (T, 219) or (T, 221) frame vectors at 20 fps (the contact channels are not read), or
        (T, 24, 3) FK joints in metres, at a rate the file does not store
  .bvh  the SMPL skeleton (rd_jax.export.bvh), at the rate its Frame Time gives
A .npy is recognised by its magic bytes whatever its name; any other file is a BVH when so
named and a pickle otherwise. rd_jax.motion.resample brings what it reads to another rate.
"""
from __future__ import annotations

import pathlib
from typing import NamedTuple

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data import aist
from rd_jax.errors import DataError
from rd_jax.export.bvh import read_bvh

FRAMES_SHAPES = f"(T, {motion.POSE_DIM}) or (T, {motion.FRAME_DIM})"
JOINTS_SHAPE = f"(T, {skeleton.NUM_JOINTS}, 3)"


class MotionFile(NamedTuple):
    path: pathlib.Path
    pose: np.ndarray | None    # (T, 219) float64 root + rotations; None for a joints file
    joints: np.ndarray | None  # (T, 24, 3) joints as stored in a joints file; None otherwise
    fps: float | None          # the pose's rate; None for a joints file, which does not store it
    source: str                # "pkl", "npy" or "bvh"


def _is_npy(path: pathlib.Path) -> bool:
    with open(path, "rb") as handle:
        return handle.read(6) == b"\x93NUMPY"


def check_motion_array(array, name, allow_joints: bool = True) -> np.ndarray:
    """A frame-vector (or, with allow_joints, joints) array as read from a file or given by a
    caller: DataError naming `name` for another shape, no frames, or non-finite values."""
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
    bad = ~np.isfinite(array)
    if bad.any():
        raise DataError(f"{name}: values must be finite (NaN/inf at frame {int(np.argwhere(bad)[0, 0])})")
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
    if not path.is_file():
        raise DataError(f"{path}: file not found")
    if _is_npy(path):
        try:
            array = np.load(path, allow_pickle=False)
        except Exception as error:  # truncated or foreign files raise many types
            raise DataError(f"{path}: unreadable .npy ({type(error).__name__}: {error})") from None
        array = check_motion_array(array, path, allow_joints)
        if array.ndim == 3:
            return MotionFile(path, None, array, None, "npy")
        return MotionFile(path, array[:, :motion.POSE_DIM].astype(np.float64), None, float(motion.FPS), "npy")
    if path.suffix == ".bvh":
        pose, fps = read_bvh(path)
        return MotionFile(path, pose.astype(np.float64), None, fps, "bvh")
    smpl = aist.read_smpl_motion(path)
    return MotionFile(path, aist.smpl_to_frames(smpl.poses, smpl.translation, np.float64), None, smpl.fps, "pkl")
