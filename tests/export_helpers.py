"""Synthetic dances shared by the tests/test_export_*.py files."""
import numpy as np

from rd_jax import motion, skeleton


def random_rotations(rng, shape):
    """(*shape, 3, 3) rotations with uniformly random axes and angles in [0, pi]."""
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    return skeleton.axis_angle_to_matrix(axis * rng.uniform(0, np.pi, size=shape + (1,)))


def random_frames(rng, num_frames, contacts=False):
    """(T, 219) or (T, 221) float32 frames: random rotations, root within a few metres."""
    root = rng.uniform(-2.0, 2.0, size=(num_frames, 3))
    contact = rng.uniform(size=(num_frames, 2)) if contacts else None
    return motion.pack_frames(root, random_rotations(rng, (num_frames, 24)), contact).astype(np.float32)


def elementary_rotation(axis, degrees):
    """(T,) degrees about "X", "Y" or "Z" -> (T, 3, 3), written out independently of rd_jax."""
    t = np.radians(np.asarray(degrees, dtype=np.float64))
    c, s, o, z = np.cos(t), np.sin(t), np.ones_like(t), np.zeros_like(t)
    if axis == "X":
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.array(rows).transpose(2, 0, 1)


def channels_to_matrix(channel_names, values):
    """BVH rotation channels (in file order) and (T, 3) degrees -> (T, 3, 3) = R_0 @ R_1 @ R_2."""
    result = np.broadcast_to(np.eye(3), (len(values), 3, 3))
    for name, column in zip(channel_names, np.asarray(values).T):
        result = result @ elementary_rotation(name[0], column)
    return result
