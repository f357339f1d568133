"""Shared checks of every output writer (the files are written through rd_jax.data.files)."""
from __future__ import annotations


import numpy as np

from rd_jax import motion
from rd_jax.errors import ExportError, plural


def check_frames(frames, *, name: str = "frames") -> np.ndarray:
    """Validate a dance before it is written.

    Args:
      frames: (T, 219) or (T, 221) frame vectors (SPEC §1.2), any float-convertible array.
      name: how the array is named in error messages (e.g. the output file).
    Returns:
      (T, 219|221) float64 copy.
    Raises:
      ExportError naming `name` and the problem (wrong shape, no frames, NaN or infinity).
    """
    array = np.asarray(frames)
    if array.ndim != 2 or array.shape[-1] not in (motion.POSE_DIM, motion.FRAME_DIM):
        raise ExportError(
            f"{name}: expected frames of shape (T, {motion.POSE_DIM}) or (T, {motion.FRAME_DIM}), "
            f"got {array.shape}")
    if array.shape[0] == 0:
        raise ExportError(f"{name}: no frames to write")
    if not np.issubdtype(array.dtype, np.number):
        raise ExportError(f"{name}: frames must be numeric, got dtype {array.dtype}")
    array = array.astype(np.float64)
    bad = ~np.isfinite(array)
    if bad.any():
        first = int(np.argwhere(bad.any(axis=-1))[0, 0])
        raise ExportError(f"{name}: NaN or infinity in {plural(int(bad.any(axis=-1).sum()), 'frame')} "
                         f"(first at frame {first})")
    return array

