"""Slow, obviously correct references shared by several test files."""
import numpy as np

from rd_jax import skeleton
from rd_jax.synthdance import moves


def frames_to_next_beat(beats, num_frames, cap):
    """Frames from t to the first beat at or after t, capped (cap where no later beat)."""
    out = []
    for t in range(num_frames):
        later = [b - t for b in beats if b >= t]
        out.append(min(min(later), cap) if later else cap)
    return np.array(out)


def mirror_joints(joints):
    """Reflect joint positions in the x = 0 plane and swap left/right: (..., 24, 3) -> same."""
    joints = np.asarray(joints)
    return joints[..., skeleton.MIRROR_PERMUTATION, :] * np.array([-1.0, 1.0, 1.0], joints.dtype)


def within_joint_limits(axis_angles: np.ndarray, tolerance: float = 1e-6) -> bool:
    """Whether every (..., 24, 3) axis-angle component lies inside rd_jax.synthdance.moves.JOINT_LIMITS."""
    limits = moves.JOINT_LIMITS
    return bool(np.all(axis_angles >= limits[:, 0] - tolerance) and np.all(axis_angles <= limits[:, 1] + tolerance))


def planted_foot_speeds(joints: np.ndarray, fps: float = 60.0, near_floor_m: float = 0.005,
                        floor_height: float = 0.0) -> np.ndarray:
    """Foot skating measure: horizontal speeds (m/s) of the ankle/toe joints over every frame
    pair in which the joint touches the floor (within near_floor_m) at both ends.

    joints (N, 24, 3) FK positions, y up -> (M,) speeds, M = number of such joint-frame pairs.
    """
    feet = joints[:, moves.FOOT_JOINTS]
    touching = feet[:, :, 1] - floor_height < near_floor_m
    speed = np.linalg.norm(np.diff(feet[:, :, [0, 2]], axis=0), axis=-1) * fps
    return speed[touching[1:] & touching[:-1]]
