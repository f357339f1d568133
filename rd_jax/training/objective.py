"""Robust Dancer's training objective on a sampler batch (SPEC §3), as a pure loss function."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rd_jax import motion
from rd_jax.model import losses
from rd_jax.model.config import ModelConfig
from rd_jax.model.robust_dancer import RobustDancer


def example_batch(model_config: ModelConfig, history_frames: int, batch_size: int = 1) -> dict:
    """Zeros shaped like a sampler batch (B, L = W + N, H as in rd_jax.data.sampler)."""
    c = model_config
    w, frames, music = c.window, c.frame_dim, c.music_dim
    return {
        "motion": np.zeros((batch_size, c.tokens, frames), np.float32),
        "beats": np.zeros((batch_size, c.tokens), np.int32),
        "motion_exemplar": np.zeros((batch_size, w, frames), np.float32),
        "music_exemplar": np.zeros((batch_size, w, music), np.float32),
        "music_positive": np.zeros((batch_size, w, music), np.float32),
        "music_negative": np.zeros((batch_size, w, music), np.float32),
        "history": np.zeros((batch_size, history_frames, frames), np.float32),
        "history_mask": np.ones((batch_size, history_frames), bool),
        "style": np.zeros((batch_size,), np.int32),
    }


def _model_inputs(batch: dict, window: int) -> dict:
    return dict(motion_window=batch["motion"][:, :window], beats=batch["beats"],
                music_exemplar=batch["music_exemplar"], motion_exemplar=batch["motion_exemplar"],
                history=batch["history"], history_mask=batch["history_mask"])


def init_params(model: RobustDancer, rng: jax.Array, history_frames: int):
    """Fresh parameters (the "params" collection) from `rng`."""
    inputs = _model_inputs(example_batch(model.config, history_frames), model.config.window)
    return model.init({"params": rng}, **inputs, deterministic=True)["params"]


def noisy_window(motion_window, rng, std: float):
    """(B, W, 221) input frames with N(0, std²) added to the 219 pose values (not the contacts).

    Training on perturbed inputs against clean targets teaches the generator to steer a slightly
    wrong state back, which is what the autoregressive rollout needs once its own errors are fed
    back (exposure bias); std 0 returns the window unchanged.
    """
    if std == 0:
        return motion_window
    noise = std * jax.random.normal(rng, motion_window.shape, motion_window.dtype)
    return motion_window + noise.at[..., motion.POSE_DIM:].set(0)


def make_loss_fn(model: RobustDancer, weights: losses.LossWeights = losses.LossWeights(),
                 input_noise: float = 0.0):
    """loss_fn(params, batch, rng, deterministic) -> (total loss, {"rotation", "root",
    "contact", "triplet"}): teacher-forced prediction of frames W..L-1 from frames 0..W-1,
    plus the triplet loss on the music style of the exemplar vs. the positive/negative windows.
    When not deterministic, the input frames get `input_noise` (see noisy_window)."""
    window = model.config.window

    def loss_fn(params, batch, rng, deterministic):
        variables = {"params": params}
        generation_rng, style_rng, noise_rng = jax.random.split(rng, 3)
        inputs = _model_inputs(batch, window)
        if not deterministic:
            inputs["motion_window"] = noisy_window(inputs["motion_window"], noise_rng, input_noise)
        outputs = model.apply(variables, **inputs, deterministic=deterministic,
                              rngs={"dropout": generation_rng})
        # Positive and negative windows share one encoder pass: half the kernel launches.
        contrast = model.apply(
            variables, jnp.concatenate([batch["music_positive"], batch["music_negative"]]),
            deterministic, method=RobustDancer.encode_music_style, rngs={"dropout": style_rng})
        positive, negative = jnp.split(contrast, 2)
        loss, terms = losses.total_loss(outputs["prediction"], batch["motion"][:, window:],
                                        outputs["music_style"], positive, negative, weights)
        terms.pop("total")
        return loss, terms

    return loss_fn
