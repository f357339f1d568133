"""The model-space frame vector (SPEC §1.2): root (3) · 24 rotation matrices (216) · contacts (2).

Output files drop the two contact channels and keep the 219 pose values.
"""
from __future__ import annotations

from rd_jax import skeleton

ROOT = slice(0, 3)
ROTATIONS = slice(3, 219)
CONTACTS = slice(219, 221)
POSE_DIM = 219
FRAME_DIM = 221
FPS = 20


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
