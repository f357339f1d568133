"""Foot lock: remove foot sliding where the model predicts contact, by moving the root.

Off by default (SPEC leaves it to the user); it edits only the horizontal root translation,
so poses, heights and contacts are untouched and the correction is a rigid shift per frame.
"""
from __future__ import annotations

import numpy as np

from rd_jax import motion
from rd_jax.export.files import ExportError, check_frames
from rd_jax.plausibility import ANKLES, HORIZONTAL, planted_shift


def foot_lock(frames, threshold: float = 0.5) -> np.ndarray:
    """Keep each contacting ankle fixed on the floor plane by shifting the root horizontally.

    A foot is planted over the step t-1 -> t when its contact is above `threshold` at both
    frames. Each step, the root is moved by minus the mean horizontal displacement of the
    planted ankles, and the shifts accumulate. So during a one-foot contact span that ankle
    does not move horizontally at all, and because the correction is a running sum of
    per-step displacements it never jumps at span boundaries (no separate blending needed).
    With both feet planted each keeps half of their relative slide: one rigid shift cannot
    fix two feet that move apart.

    Args:
      frames: (T, 221) frames whose last two channels are predicted contacts (left, right).
      threshold: contact probability above which a foot counts as planted.
    Returns:
      (T, 221) frames, same dtype, with only root x and z changed.
    """
    original = np.asarray(frames)
    checked = check_frames(original, name="foot lock input")
    if checked.shape[-1] != motion.FRAME_DIM:
        raise ExportError(f"foot lock needs ({len(checked)}, {motion.FRAME_DIM}) frames with contact "
                          f"channels, got {checked.shape}")
    ankles = motion.frames_to_joints(checked)[:, list(ANKLES)]  # (T, 2, 3)
    contact = checked[:, motion.CONTACTS]  # (T, 2)
    correction = planted_shift(ankles[:-1], ankles[1:], contact[:-1], contact[1:], threshold)  # (T-1, 2)
    shift = np.concatenate([np.zeros((1, 2)), np.cumsum(correction, axis=0)])  # (T, 2 axes)
    locked = checked.copy()
    locked[:, list(HORIZONTAL)] += shift
    return locked.astype(original.dtype if np.issubdtype(original.dtype, np.floating) else np.float64)
