"""SMPL skeleton, rotation conversions and forward kinematics (SPEC §1.3).

Every function accepts numpy arrays or jax arrays (also inside `jax.jit`) and returns the
same kind it was given, so the data pipeline, the rollout and the metrics share one
implementation. No SMPL model file is needed: the rest offsets below are those of the SMPL
male model with zero shape coefficients, which is what the published AIST++ metrics use.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

NUM_JOINTS = 24

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

SMPL_JOINT_NAMES = (
    "root", "lhip", "rhip", "belly", "lknee", "rknee", "spine", "lankle", "rankle", "chest",
    "ltoes", "rtoes", "neck", "linshoulder", "rinshoulder", "head", "lshoulder", "rshoulder",
    "lelbow", "relbow", "lwrist", "rwrist", "lhand", "rhand",
)

# Offset of each joint from its parent in the rest pose, metres (row 0 unused: the root).
SMPL_OFFSETS = np.array([
    [0.0, 0.0, 0.0],
    [0.05858135, -0.08228004, -0.01766408], [-0.06030973, -0.09051332, -0.01354254],
    [0.00443945, 0.12440352, -0.03838522], [0.04345142, -0.38646945, 0.00803700],
    [-0.04325663, -0.38368791, -0.00484304], [0.00448844, 0.13795640, 0.02682033],
    [-0.01479032, -0.42687458, -0.03742800], [0.01905555, -0.42004550, -0.03456167],
    [-0.00226458, 0.05603239, 0.00285505], [0.04105436, -0.06028581, 0.12204243],
    [-0.03483987, -0.06210566, 0.13032329], [-0.01339020, 0.21163553, -0.03346758],
    [0.07170245, 0.11399969, -0.01889817], [-0.08295366, 0.11247234, -0.02370739],
    [0.01011321, 0.08893734, 0.05040987], [0.12292141, 0.04520509, -0.01904600],
    [-0.11322832, 0.04685326, -0.00847207], [0.25533190, -0.01564902, -0.02294649],
    [-0.26012748, -0.01436928, -0.03126873], [0.26570925, 0.01269811, -0.00737473],
    [-0.26910836, 0.00679372, -0.00602676], [0.08669055, -0.01063603, -0.01559429],
    [-0.08875370, -0.00865157, -0.01010708],
], dtype=np.float64)

# Pelvis position in the rest pose: FK places the root joint at translation + J0.
SMPL_J0 = np.array([-0.00217368, -0.24078914, 0.02858380], dtype=np.float64)

# Left/right joint pairs swapped by mirroring (SPEC §1.2).
MIRROR_PAIRS = ((1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21), (22, 23))


def _mirror_permutation() -> np.ndarray:
    perm = np.arange(NUM_JOINTS)
    for left, right in MIRROR_PAIRS:
        perm[left], perm[right] = right, left
    return perm


MIRROR_PERMUTATION = _mirror_permutation()


def rest_joint_positions() -> np.ndarray:
    """(24, 3) joint positions of the rest pose with zero translation (float64)."""
    positions = np.zeros((NUM_JOINTS, 3))
    positions[0] = SMPL_J0
    for joint in range(1, NUM_JOINTS):
        positions[joint] = positions[SMPL_PARENTS[joint]] + SMPL_OFFSETS[joint]
    return positions


def _xp(*arrays):
    """jax.numpy if any argument is a jax array (or tracer), else numpy."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def _float(x):
    xp = _xp(x)
    x = xp.asarray(x)
    return x if xp.issubdtype(x.dtype, xp.floating) else x.astype(xp.float32)


def axis_angle_to_matrix(axis_angle):
    """Rodrigues' formula. (..., 3) axis-angle -> (..., 3, 3) rotation matrices.

    Near angle 0 the sin/cos ratios are replaced by their Taylor series so values and
    gradients stay finite.
    """
    xp = _xp(axis_angle)
    aa = _float(axis_angle)
    theta_sq = xp.sum(aa * aa, axis=-1)
    small = theta_sq < 1e-8
    safe_sq = xp.where(small, 1.0, theta_sq)
    theta = xp.sqrt(safe_sq)
    # a = sin(t)/t, b = (1 - cos(t))/t^2
    a = xp.where(small, 1.0 - theta_sq / 6.0, xp.sin(theta) / theta)
    b = xp.where(small, 0.5 - theta_sq / 24.0, (1.0 - xp.cos(theta)) / safe_sq)
    x, y, z = aa[..., 0], aa[..., 1], aa[..., 2]
    zero = xp.zeros_like(x)
    k = xp.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(aa.shape[:-1] + (3, 3))
    eye = xp.eye(3, dtype=aa.dtype)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_quaternion(matrix):
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z), w >= 0.

    Shepperd's method: of the four algebraically equivalent formulas the one with the
    largest pivot is used, which is stable for every rotation including angle pi.
    """
    xp = _xp(matrix)
    m = _float(matrix)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    candidates = xp.stack([
        xp.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], axis=-1),
        xp.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], axis=-1),
        xp.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], axis=-1),
        xp.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], axis=-1),
    ], axis=-2)  # (..., 4, 4); row i is 4 q_i q
    pivots = xp.stack([m00 + m11 + m22, m00, m11, m22], axis=-1)
    pivots = pivots - xp.stack([xp.zeros_like(m00), m11 + m22, m00 + m22, m00 + m11], axis=-1)
    best = xp.argmax(pivots, axis=-1)
    q = xp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / xp.linalg.norm(q, axis=-1, keepdims=True)
    return xp.where(q[..., :1] < 0, -q, q)


def quaternion_to_axis_angle(quaternion):
    """(..., 4) quaternions (w, x, y, z) -> (..., 3) axis-angle with angle in [0, pi]."""
    xp = _xp(quaternion)
    q = _float(quaternion)
    q = xp.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    sin_half = xp.linalg.norm(v, axis=-1)
    angle = 2.0 * xp.arctan2(sin_half, w)
    small = sin_half < 1e-6
    # angle / sin(angle/2) -> 2 / w as the angle goes to zero
    scale = xp.where(small, 2.0 / xp.maximum(w, 1e-6), angle / xp.where(small, 1.0, sin_half))
    return v * scale[..., None]


def matrix_to_axis_angle(matrix):
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle (angle in [0, pi])."""
    return quaternion_to_axis_angle(matrix_to_quaternion(matrix))


def orthonormalize(matrix):
    """Nearest rotation (Frobenius norm) to each (..., 3, 3) matrix, via SVD with det fix.

    Used before feeding predicted rotations back into the autoregressive rollout.
    """
    xp = _xp(matrix)
    m = _float(matrix)
    u, _, vt = xp.linalg.svd(m)
    det = xp.linalg.det(u @ vt)
    flip = xp.stack([xp.ones_like(det), xp.ones_like(det), xp.sign(det) + (det == 0)], axis=-1)
    return (u * flip[..., None, :]) @ vt


def forward_kinematics(rotations, root_translation):
    """SMPL-male forward kinematics (SPEC §1.3).

    Args:
      rotations: (..., 24, 3, 3) local joint rotations (joint 0 = global orientation).
      root_translation: (..., 3) world translation in metres (AIST++ `smpl_trans / scaling`).
    Returns:
      (..., 24, 3) joint positions: p_0 = translation + J0, p_i = p_parent + G_parent offset_i.
    """
    xp = _xp(rotations, root_translation)
    rot = _float(rotations)
    trans = xp.asarray(root_translation, dtype=rot.dtype)
    offsets = xp.asarray(SMPL_OFFSETS, dtype=rot.dtype)
    global_rot = [rot[..., 0, :, :]]
    positions = [trans + xp.asarray(SMPL_J0, dtype=rot.dtype)]
    for joint in range(1, NUM_JOINTS):
        parent = SMPL_PARENTS[joint]
        positions.append(positions[parent] + global_rot[parent] @ offsets[joint])
        global_rot.append(global_rot[parent] @ rot[..., joint, :, :])
    return xp.stack(positions, axis=-2)


def smpl_poses_to_joints(smpl_poses, root_translation):
    """(..., 72) axis-angle poses + (..., 3) translation -> (..., 24, 3) FK joints."""
    xp = _xp(smpl_poses)
    poses = _float(smpl_poses)
    rot = axis_angle_to_matrix(poses.reshape(poses.shape[:-1] + (NUM_JOINTS, 3)))
    return forward_kinematics(rot, xp.asarray(root_translation, dtype=rot.dtype))
