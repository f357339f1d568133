"""The rollout's physical corrections of each new frame (RolloutConfig.ground / plant_feet /
plant_floor_feet / upright_deg / joint_limit_sigmas), small pure functions of jax arrays.

`constrain_frames` applies them to a step's new frames in a fixed order:
1. `limit_joints`: every joint but the global orientation turned back within its limit;
2. `stand_upright`: the global orientation turned about the pelvis so the torso leans at most
   upright_deg;
3. `plant`: the root shifted horizontally so planted feet keep their place since the previous
   frame (predicted contacts, or toes on the floor);
4. `put_on_floor`: the root shifted vertically so the lowest joint is on the seed's floor.
The first two depend on their frame alone and run on all of a step's frames at once; the last
two follow each other frame by frame, as a planted foot stays where the corrected previous
frame put it. Contacts are never changed, the joint angles only by the limits.
"""
from __future__ import annotations

import jax.numpy as jnp

from rd_jax import motion, plausibility

ORIENTATION = slice(3, 12)  # the global orientation's 3x3 block of a frame vector
HORIZONTAL = list(plausibility.HORIZONTAL)


def joint_limits(config, sigmas: float):
    """A ModelConfig's motion statistics -> (mean rotations (24, 3, 3), max angles (24,)) float32
    for limit_joints, `sigmas` spreads wide (rd_jax.plausibility.joint_limits); None for 0."""
    if not sigmas > 0:
        return None
    if not config.motion_std:
        raise ValueError("joint limits need the model's motion statistics (data.normalize_motion)")
    return tuple(jnp.asarray(a, jnp.float32) for a in
                 plausibility.joint_limits(config.motion_mean, config.motion_std, sigmas))


def limit_joints(frames, mean_rotations, max_angles):
    """(..., 221) frames -> the same with every joint rotation turned no further than its
    (24,) max angle from its (24, 3, 3) mean rotation."""
    rotations = frames[..., motion.ROTATIONS].reshape(-1, 24, 3, 3)
    limited = plausibility.limit_joint_rotations(rotations, mean_rotations, max_angles)
    return frames.at[..., motion.ROTATIONS].set(limited.reshape(frames.shape[:-1] + (216,)))


def stand_upright(frames, max_tilt_deg: float, joints=None):
    """(..., 221) frames (and their FK joints, when known) -> the same with the global orientation
    turned about the pelvis so the pelvis-to-neck line leans at most `max_tilt_deg` from vertical."""
    joints = motion.frames_to_joints(frames) if joints is None else joints
    orientation = frames[..., ORIENTATION].reshape(-1, 3, 3)
    turned = plausibility.upright_rotation(joints.reshape(-1, 24, 3), max_tilt_deg) @ orientation
    return frames.at[..., ORIENTATION].set(turned.reshape(frames.shape[:-1] + (9,)))


def plant(frame, previous_frame, *, predicted: bool, on_floor: bool, joints=None):
    """(B, 221) frame after (B, 221) the previous one -> (the frame shifted horizontally so the
    feet planted over the step stay put, its joints shifted alike). A foot is planted when its
    predicted contact holds in both frames (`predicted`), or its toes are on the floor in both
    (`on_floor`, plausibility.feet_on_floor); with `on_floor` the toes are held, else the ankles
    (a foot rolling on its toes keeps them, not its ankle, in place). Mean shift of the planted
    feet, none without one (plausibility.planted_shift)."""
    joints = motion.frames_to_joints(frame) if joints is None else joints
    joints_before = motion.frames_to_joints(previous_frame)
    contacts = [f[:, motion.CONTACTS] * predicted for f in (previous_frame, frame)]  # 0: the floor decides
    if on_floor:
        contacts = [jnp.maximum(c, plausibility.feet_on_floor(j)) for c, j in zip(contacts, (joints_before, joints))]
    feet = list(plausibility.FEET if on_floor else plausibility.ANKLES)
    shift = plausibility.planted_shift(joints_before[:, feet], joints[:, feet], *contacts)
    return frame.at[:, HORIZONTAL].add(shift), joints.at[..., HORIZONTAL].add(shift[:, None])


def put_on_floor(frames, floor, joints=None):
    """(..., 221) frames (and their FK joints, when known) -> the same shifted vertically so each
    one's lowest joint is at `floor` (broadcastable to ...)."""
    joints = motion.frames_to_joints(frames) if joints is None else joints
    return frames.at[..., 1].add(plausibility.floor_shift(joints, floor))


def constrain_frames(new_frames, previous_frame, floor, *, ground: bool, plant_feet: bool,
                     upright_deg: float = 0.0, limits=None, plant_floor_feet: bool = False):
    """(B, S, 221) new frames after (B, 221) the previous one -> the frames corrected in the order
    of the module docstring: with `limits` (joint_limits) limit_joints, with `upright_deg` > 0
    stand_upright, with `plant_feet` / `plant_floor_feet` plant on predicted contacts / on the
    floor, with `ground` put_on_floor at the (B,) `floor`."""
    if not (ground or plant_feet or plant_floor_feet or upright_deg > 0 or limits is not None):
        return new_frames
    frames = new_frames if limits is None else limit_joints(new_frames, *limits)
    joints = motion.frames_to_joints(frames)
    if upright_deg > 0:
        frames = stand_upright(frames, upright_deg, joints)
        joints = motion.frames_to_joints(frames)
    if not (plant_feet or plant_floor_feet):
        return put_on_floor(frames, floor[:, None], joints) if ground else frames
    corrected = []
    for s in range(frames.shape[1]):
        frame, frame_joints = plant(frames[:, s], previous_frame, predicted=plant_feet, on_floor=plant_floor_feet,
                                    joints=joints[:, s])
        if ground:
            frame = put_on_floor(frame, floor, frame_joints)
        corrected.append(frame)
        previous_frame = frame
    return jnp.stack(corrected, axis=1)
