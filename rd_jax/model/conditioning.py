"""What the networks see of their inputs: optional standardisation and horizontal invariance.

Every input goes through here inside the model, so training, validation and the rollout feed
the same raw frames (SPEC §1.2 layout) and music features (§1.4) and cannot disagree.

- Standardisation (SPEC §1.2 / §1.4 config option): with the training set's per-channel mean
  and std stored in the ModelConfig, motion and music inputs become (x − mean) / std. Motion
  stds are floored at MOTION_STD_FLOOR: more than half of the rotation entries barely vary in
  training, and dividing by their tiny stds would turn a rollout's small errors into huge inputs
  (music stds likewise at MUSIC_STD_FLOOR).
- Horizontal invariance (`root_xz_relative`): the generator window and the motion exemplar see
  root x and z relative to their last frame, and the long-history encoder sees no root x, z at
  all (it works frame by frame, so it cannot take a window-relative origin). The model then
  cannot tell where on the floor the dancer stands, so a dance that has wandered off the
  training area is still an input the networks know.
- Velocities (`velocity_input`): the window's frame-to-frame differences per second (zero for
  its first frame and for the generator's padding), appended to each frame. The root's
  velocity is then one input channel instead of a small difference between two tokens the
  attention has to find, which is what the next frame's root mostly depends on.
- The heading frame (`heading_frame`): the window turned about the vertical so that its last
  frame faces +z (root x, z and the root rotation; the local joint rotations do not depend on
  it) and each history frame with its own heading taken out, so that no input says which way
  the dancer faces. The prediction is made in that frame and turned back (`prediction`). With
  `absolute_outputs` the head states the root's height, pitch and roll, the contacts and, for
  "pose", every joint rotation as the training mean plus its output, instead of adding a change
  to the last frame: a step's error in them is then not carried into the next step, where a
  residual integrates it (the lean of docs/long_dances.md); with `mean_pull` < 1 they stay
  changes, but from the last frame moved that share of the way to the mean, so an error decays
  instead of being carried on whole (the torso's rotations by their own share, `torso_pull`).
  Root x, z and the heading stay changes from the last frame.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rd_jax import motion
from rd_jax.model.config import ModelConfig

ROOT_XZ = jnp.array([0, 2])
ROOT_ROTATION = slice(3, 12)
# Channels the head states outright for each `absolute_outputs`: root height (1), the root
# rotation (3:12), for "pose" every joint rotation (12:219), and the contacts (219:221).
_ABSOLUTE = {"root": [1, *range(3, 12), 219, 220], "pose": [1, *range(3, 221)]}
# The torso's rotations (`torso_pull`): the root's (3:12) and those of the spine joints 3, 6, 9.
_TORSO = [*range(3, 12), *(channel for joint in (3, 6, 9) for channel in range(3 + 9 * joint, 12 + 9 * joint))]
MOTION_STD_FLOOR = 0.1
MUSIC_STD_FLOOR = 0.01


def _motion_moments(config: ModelConfig):
    """(mean, std) (221,) as used on motion inputs, or None without statistics."""
    if not config.extensions.motion_mean:
        return None
    mean = jnp.asarray(config.extensions.motion_mean, jnp.float32)
    std = jnp.maximum(jnp.asarray(config.extensions.motion_std, jnp.float32), MOTION_STD_FLOOR)
    if config.extensions.root_xz_relative:  # relative (or dropped) x, z are centred on 0 by construction
        mean = mean.at[ROOT_XZ].set(0.0)
    return mean, std


def _standardize_motion(config: ModelConfig, frames):
    moments = _motion_moments(config)
    if moments is None:
        return frames
    mean, std = moments
    return (frames - mean.astype(frames.dtype)) / std.astype(frames.dtype)


def heading(frames):
    """(..., F) frames -> (cos, sin), each (...,), of every frame's heading: the angle about the
    vertical (+y) of the rotation about it nearest the root rotation R, atan2(R02 - R20,
    R00 + R22); 0 faces +z. A root turned upside down about a horizontal axis has no heading and
    is given 0. The heading chooses a frame of reference, so no gradient flows through it."""
    r = frames[..., ROOT_ROTATION]
    sin, cos = r[..., 2] - r[..., 6], r[..., 0] + r[..., 8]
    norm2 = sin * sin + cos * cos
    defined = norm2 > 1e-8
    norm = jnp.sqrt(jnp.where(defined, norm2, 1.0))
    return (jax.lax.stop_gradient(jnp.where(defined, cos / norm, 1.0)),
            jax.lax.stop_gradient(jnp.where(defined, sin / norm, 0.0)))


def turn(frames, cos, sin):
    """(..., F) frames turned about the vertical by the angle (cos, sin) (broadcast against
    frames' leading axes): root x, z and the root rotation (left-multiplied by R_y)."""
    cos, sin = cos[..., None], sin[..., None]
    x, z = frames[..., 0:1], frames[..., 2:3]
    root = frames[..., ROOT_ROTATION]
    row0, row1, row2 = root[..., 0:3], root[..., 3:6], root[..., 6:9]
    return jnp.concatenate([cos * x + sin * z, frames[..., 1:2], cos * z - sin * x,
                            cos * row0 + sin * row2, row1, cos * row2 - sin * row0, frames[..., 12:]], axis=-1)


def window_frame(config: ModelConfig, frames):
    """(B, T, 221) raw window frames -> (the frames as the networks see them before
    standardisation: root x, z relative to the last frame with `root_xz_relative`, turned into
    its heading with `heading_frame`; the last frame's heading (cos, sin) (B, 1), or None)."""
    frames = jnp.asarray(frames)
    if config.extensions.root_xz_relative:
        frames = frames.at[..., ROOT_XZ].add(-frames[..., -1:, ROOT_XZ])
    if not config.extensions.heading_frame:
        return frames, None
    cos, sin = heading(frames[:, -1])
    return turn(frames, cos[:, None], -sin[:, None]), (cos[:, None], sin[:, None])


def window_input(config: ModelConfig, frames):
    """(B, T, 221) raw window frames -> what the generator and motion encoder embed:
    (B, T, 221), or (B, T, 442) with `velocity_input`."""
    frames = jnp.asarray(frames)
    conditioned, turned = window_frame(config, frames)
    if turned is not None:  # velocities in the heading frame too
        frames = conditioned
    conditioned = _standardize_motion(config, conditioned)
    if not config.extensions.velocity_input:
        return conditioned
    velocity = jnp.diff(frames, axis=1, prepend=frames[:, :1]) * motion.FPS  # first frame: zero
    return jnp.concatenate([conditioned, velocity], axis=-1)


def history_input(config: ModelConfig, frames):
    """(B, T, 221) raw history frames -> what the long-history encoder embeds (frame by frame)."""
    frames = jnp.asarray(frames)
    if config.extensions.root_xz_relative:
        frames = frames.at[..., ROOT_XZ].set(0.0)
    if config.extensions.heading_frame:
        cos, sin = heading(frames)
        frames = turn(frames, cos, -sin)
    return _standardize_motion(config, frames)


def _absolute_base(config: ModelConfig):
    """(221,) what an absolute channel's head output is added to: the training mean (the
    rotations' identity and zeros without statistics), the root rotation's identity."""
    identity = np.tile(np.eye(3, dtype=np.float32).reshape(9), 24)
    base = np.concatenate([np.zeros(3, np.float32), identity, np.zeros(2, np.float32)])
    if config.extensions.motion_mean:
        base = np.asarray(config.extensions.motion_mean, np.float32).copy()
    base[ROOT_ROTATION] = identity[:9]
    return jnp.asarray(base)


def prediction(config: ModelConfig, change, padded):
    """The generator head's output times output_scale (B, n, 221) and the padded raw window
    (B, L, 221) -> the predicted raw frames (B, n, 221): the last frame plus the change, or with
    `heading_frame` that sum taken in the heading frame and turned back, the absolute channels'
    last frame first moved `mean_pull` of the way to their base (_absolute_base), the torso's
    `torso_pull` of it where set."""
    if not config.extensions.heading_frame:
        return change + padded[:, config.window:]
    window, (cos, sin) = window_frame(config, padded)
    base = window[:, config.window:]
    if config.extensions.absolute_outputs != "none":
        pull = np.zeros(motion.FRAME_DIM, np.float32)
        pull[_ABSOLUTE[config.extensions.absolute_outputs]] = config.extensions.mean_pull
        if config.extensions.torso_pull:
            pull[_TORSO] = np.where(pull[_TORSO] > 0, config.extensions.torso_pull, 0.0)
        base = base + pull * (_absolute_base(config) - base)
    predicted = turn(change + base, cos, sin)
    return predicted.at[..., ROOT_XZ].add(padded[:, -1:, ROOT_XZ])


def output_scale(config: ModelConfig):
    """(221,) factor on the generator head's output: the motion std, so the head predicts
    standardised changes; 1 without statistics."""
    moments = _motion_moments(config)
    return jnp.ones((motion.FRAME_DIM,), jnp.float32) if moments is None else moments[1]


def music_input(config: ModelConfig, features):
    """(B, W, 32) raw music features -> what the music encoder embeds."""
    if not config.extensions.music_mean:
        return features
    mean = jnp.asarray(config.extensions.music_mean, features.dtype)
    std = jnp.maximum(jnp.asarray(config.extensions.music_std, features.dtype), MUSIC_STD_FLOOR)
    return (features - mean) / std
