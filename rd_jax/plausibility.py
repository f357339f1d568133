"""Physical plausibility of generated frames: planted feet do not slide, the body stands on the
floor, the torso does not lean further than a dancer keeps balance.

The first two are rigid root shifts, the third a rotation of the global orientation about the
pelvis, so the body's own joint angles and contacts are untouched. They serve the post-hoc foot
lock of exported dances (rd_jax.export.footlock) and the rollout's optional constraints
(rd_jax.generation.corrections), where a corrected frame is what the model sees next. numpy or
jax arrays alike.
"""
from __future__ import annotations

from rd_jax import skeleton

PELVIS, NECK = 0, 12
ANKLES = (7, 8)  # left, right: the joints whose contacts are channels 219 and 220 (SPEC §1.2)
FEET = (10, 11)  # left, right foot (toe-base) joints
FLOOR_CONTACT_M = 0.03  # a foot this close to the frame's lowest joint stands on the floor
HORIZONTAL = (0, 2)  # x and z; y is up
CONTACT_THRESHOLD = 0.5


def planted_shift(ankles_before, ankles_after, contacts_before, contacts_after,
                  threshold: float = CONTACT_THRESHOLD):
    """The horizontal root shift that keeps planted feet in place over one step.

    A foot is planted over the step when its contact is above `threshold` before and after;
    the shift is minus the mean horizontal displacement of the planted ankles (zero when none
    is planted; with both planted each keeps half of their relative slide, as one rigid shift
    cannot fix two feet that move apart).

    ankles_* (..., 2, 3) left/right ankle positions, contacts_* (..., 2) -> (..., 2) x, z shift.
    """
    xp = skeleton._xp(ankles_before, ankles_after, contacts_before, contacts_after)
    planted = ((contacts_before > threshold) & (contacts_after > threshold)).astype(ankles_after.dtype)
    step = (ankles_after - ankles_before)[..., list(HORIZONTAL)]  # (..., 2 feet, 2 axes)
    count = xp.maximum(planted.sum(axis=-1, keepdims=True), 1.0)
    return -(step * planted[..., None]).sum(axis=-2) / count


def feet_on_floor(joints):
    """(..., 24, 3) joints -> (..., 2) 1.0 where the left / right foot is within FLOOR_CONTACT_M of
    the frame's lowest joint, else 0.0: a contact read from the geometry, not predicted."""
    height = joints[..., list(FEET), 1] - joints[..., 1].min(axis=-1, keepdims=True)
    return (height < FLOOR_CONTACT_M).astype(joints.dtype)


def floor_shift(joints, floor):
    """(..., 24, 3) joints, floor height (broadcastable to ...) -> (...) vertical root shift that
    puts the lowest joint on the floor (up for a sunken body, down for a floating one)."""
    return floor - joints[..., 1].min(axis=-1)


def upright_rotation(joints, max_tilt_deg: float):
    """(..., 24, 3) joints -> (..., 3, 3) world rotation about the pelvis that brings the
    pelvis-to-neck line back to `max_tilt_deg` from vertical where it leans further (the
    smallest such rotation, about the horizontal axis across the lean), identity elsewhere."""
    xp = skeleton._xp(joints)
    torso = joints[..., NECK, :] - joints[..., PELVIS, :]
    torso = torso / xp.maximum(xp.linalg.norm(torso, axis=-1, keepdims=True), 1e-9)
    tilt = xp.arccos(xp.clip(torso[..., 1], -1.0, 1.0))
    excess = xp.maximum(tilt - xp.radians(max_tilt_deg), 0.0)
    # axis torso x up, normalised; the rotation about it by -excess turns the torso towards up
    axis = xp.stack([torso[..., 2], xp.zeros_like(torso[..., 0]), -torso[..., 0]], axis=-1)
    axis = axis / xp.maximum(xp.linalg.norm(axis, axis=-1, keepdims=True), 1e-9)
    return skeleton.axis_angle_to_matrix(-axis * excess[..., None])


def joint_limits(motion_mean, motion_std, sigmas: float, floor_rad: float = 0.25):
    """Per-joint rotation limits from a training set's per-channel moments (SPEC §1.2 frame
    layout, (221,) each) -> (mean rotations (24, 3, 3), largest angles (24,) in radians).

    Joint j's mean rotation is its mean matrix projected onto a rotation; its spread is
    sqrt(sum of its 9 entries' variances / 2), about the rms angle of small rotations around
    the mean (|R - M|_F ~ sqrt(2) angle); the limit is `sigmas` spreads, at least `floor_rad`.
    The global orientation (joint 0) gets no limit (pi): heading is free and its lean is the
    upright constraint's business.
    """
    import numpy as np

    mean = np.asarray(motion_mean, np.float64)[3:219].reshape(24, 3, 3)
    var = (np.asarray(motion_std, np.float64)[3:219] ** 2).reshape(24, 9)
    limits = np.maximum(sigmas * np.sqrt(var.sum(axis=1) / 2.0), floor_rad)
    limits[0] = np.pi
    return skeleton.orthonormalize(mean), np.minimum(limits, np.pi)


def rotation_from_mean(rotations, mean_rotations):
    """(..., 24, 3, 3) local rotations and (24, 3, 3) mean rotations -> (..., 24, 3) each
    joint's rotation away from its mean, as an axis-angle vector (its norm is the angle)."""
    xp = skeleton._xp(rotations, mean_rotations)
    mean = xp.asarray(mean_rotations, dtype=rotations.dtype)
    return skeleton.matrix_to_axis_angle(xp.swapaxes(mean, -1, -2) @ rotations)


def share_at_limits(rotations, mean_rotations, max_angles, tolerance: float = 0.995) -> float:
    """(..., 24, 3, 3) local rotations -> the share of joint rotations (joints 1-23; the global
    orientation has no limit) turned at least `tolerance` x their max angle from their mean
    (joint_limits): what limit_joint_rotations holds in place, or would."""
    import numpy as np

    angle = np.linalg.norm(np.asarray(rotation_from_mean(rotations, mean_rotations)), axis=-1)[..., 1:]
    return float((angle >= tolerance * np.asarray(max_angles)[1:]).mean())


def limit_joint_rotations(rotations, mean_rotations, max_angles):
    """(..., 24, 3, 3) local rotations -> the same with every joint turned no further than its
    max angle from its mean rotation (the part beyond is removed along the same axis)."""
    xp = skeleton._xp(rotations, mean_rotations)
    mean = xp.asarray(mean_rotations, dtype=rotations.dtype)
    relative = rotation_from_mean(rotations, mean)  # (..., 24, 3)
    angle = xp.linalg.norm(relative, axis=-1, keepdims=True)
    scale = xp.minimum(1.0, xp.asarray(max_angles, dtype=rotations.dtype)[:, None] / xp.maximum(angle, 1e-9))
    return mean @ skeleton.axis_angle_to_matrix(relative * scale)
