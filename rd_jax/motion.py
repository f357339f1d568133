"""The model-space frame vector (SPEC §1.2): root (3) · 24 rotation matrices (216) · contacts (2),
and the sequence layout every part of the project shares.

Output files drop the two contact channels and keep the 219 pose values.
"""
from __future__ import annotations

import numpy as np

from rd_jax import skeleton
from rd_jax.errors import DataError

ROOT = slice(0, 3)
ROTATIONS = slice(3, 219)
CONTACTS = slice(219, 221)
POSE_DIM = 219
FRAME_DIM = 221
FPS = 20
# The sequence layout (SPEC §2, §1.4). ModelConfig's defaults come from here, and so does every
# other default that has to agree with them (sampler, cache, music beats, stored seeds).
WINDOW = 40    # frames of motion the model conditions on: also the seed length
PREDICT = 7    # frames predicted per step
BEAT_CAP = 40  # frames-to-next-beat cap, the same in training and inference


def pack_frames(root, rotations, contacts=None):
    """(T, 3) root + (T, 24, 3, 3) rotations [+ (T, 2) contacts] -> (T, 219) or (T, 221)."""
    xp = skeleton._xp(root, rotations, contacts)
    root = xp.asarray(root)
    parts = [root, xp.asarray(rotations, dtype=root.dtype).reshape(root.shape[:-1] + (216,))]
    if contacts is not None:
        parts.append(xp.asarray(contacts, dtype=root.dtype))
    return xp.concatenate(parts, axis=-1)


def unpack_frames(frames):
    """(..., 219 or 221) -> (root (..., 3), rotations (..., 24, 3, 3), contacts (..., 2) or None)."""
    if frames.shape[-1] not in (POSE_DIM, FRAME_DIM):
        raise ValueError(f"frame vectors must have {POSE_DIM} or {FRAME_DIM} values, got {frames.shape}")
    rotations = frames[..., ROTATIONS].reshape(frames.shape[:-1] + (24, 3, 3))
    contacts = frames[..., CONTACTS] if frames.shape[-1] == FRAME_DIM else None
    return frames[..., ROOT], rotations, contacts


def frames_to_joints(frames):
    """(..., 219 or 221) frame vectors -> (..., 24, 3) FK joints."""
    root, rotations, _ = unpack_frames(frames)
    return skeleton.forward_kinematics(rotations, root)


def rigid_frames(frames):
    """(..., 219|221) -> the same with every rotation block projected onto the nearest rotation.

    Predicted 3x3 blocks are only approximately orthonormal: the rollout and self-fed training
    feed back the projected frames, and every output format is written from them (Euler
    angles and axis-angle can only describe rotations). numpy or jax arrays.
    """
    root, rotations, contacts = unpack_frames(frames)
    return pack_frames(root, skeleton.orthonormalize(rotations), contacts)


def resample(values, source_fps: float, target_fps: float) -> np.ndarray:
    """(T, ...) per-frame values at source_fps -> (T', ...) at target_fps.

    Integer ratios take every k-th frame (how AIST++ 60 fps becomes 20 fps); otherwise the
    values are interpolated linearly at t / target_fps within the source duration (joint
    positions, or frame vectors whose rotation blocks the caller projects back onto rotations).
    """
    values = np.asarray(values)
    if source_fps == target_fps:
        return values
    if source_fps % target_fps == 0:
        return values[::int(round(source_fps / target_fps))]
    count = int(np.floor((len(values) - 1) * target_fps / source_fps + 1e-9)) + 1
    position = np.arange(count) * (source_fps / target_fps)
    lower = np.minimum(np.floor(position).astype(int), len(values) - 1)
    upper = np.minimum(lower + 1, len(values) - 1)
    weight = (position - lower).reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - weight) * values[lower] + weight * values[upper]


# Largest entry-wise distance of a stored 3x3 block from the nearest rotation that still counts
# as a rotation matrix (float32 files written by this project are within 1e-6).
ROTATION_TOLERANCE = 0.05


def check_rotation_blocks(name, pose) -> np.ndarray:
    """DataError naming `name` unless every 3x3 block of (T, 219|221) frame vectors is (nearly,
    ROTATION_TOLERANCE) a rotation matrix: how a file of other numbers (all ones, joints
    flattened, features) is told from frame vectors."""
    _, rotations, _ = unpack_frames(np.asarray(pose)[:, :POSE_DIM])
    rotations = np.asarray(rotations, dtype=np.float64)
    deviation = np.abs(skeleton.orthonormalize(rotations) - rotations).max(axis=(1, 2, 3))
    if not np.all(deviation <= ROTATION_TOLERANCE):
        frame = int(np.argmax(np.where(np.isnan(deviation), np.inf, deviation)))
        raise DataError(f"{name}: values 3..218 are not rotation matrices (frame {frame} is "
                        f"{deviation[frame]:.3g} from the nearest rotation); is this a frame-vector file?")
    return pose
