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
"""
from __future__ import annotations

import jax.numpy as jnp

from rd_jax import motion
from rd_jax.model.config import ModelConfig

ROOT_XZ = jnp.array([0, 2])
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


def window_input(config: ModelConfig, frames):
    """(B, T, 221) raw window frames -> what the generator and motion encoder embed:
    (B, T, 221), or (B, T, 442) with `velocity_input`."""
    frames = jnp.asarray(frames)
    conditioned = frames
    if config.extensions.root_xz_relative:
        conditioned = conditioned.at[..., ROOT_XZ].add(-frames[..., -1:, ROOT_XZ])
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
    return _standardize_motion(config, frames)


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
