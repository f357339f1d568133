"""The authors' released model (SPEC §2b) from Python: an imported workdir, their training
forward and their `generate_old`, computed by the `released` preset.

    model, params = load_released("runs/released")          # after `python -m rd_jax import-release`
    out = released_forward(model, params, batch)             # out["pred"] (B, 7, 221), out["loss"], ...
    dance = released_generate(model, params, seed, beats, music, style)   # (B, 40 + steps, 219)

Inputs are numpy arrays in the release's layout (frame vectors of SPEC §1.2, raw music
features); the batch keys are the names its training loop passes to `DanceModel.forward`.
"""
from __future__ import annotations

import functools

import jax
import numpy as np

from rd_jax import api, motion
from rd_jax.errors import ArgumentError
from rd_jax.generation import planning, rollout
from rd_jax.model import ModelConfig, RobustDancer
from rd_jax.training import objective
from rd_jax.training.config import get_preset

BATCH_KEYS = ("targets", "beats", "styles", "contexts", "style_music", "same_style_music", "other_style_music")
LOSS_NAMES = {"loss": "total", "l2_loss": "rotation", "root_loss": "root", "contact_loss": "contact",
              "triplet_loss": "triplet"}


def load_released(workdir):
    """(RobustDancer, params) of a workdir written by `import-release` (or any training workdir:
    its best checkpoint); params is the "params" collection. CheckpointError (a UserError)
    when it holds no usable checkpoint (a damaged file included)."""
    workdir = planning.check_path(workdir, "workdir", "a workdir written by import-release")
    loaded = api.load_checkpoint(workdir)
    return RobustDancer(loaded.model_config), loaded.params


def _array(batch, name, ndim, dtype=np.float32):
    array = np.asarray(batch[name])
    if array.ndim != ndim or not np.issubdtype(array.dtype, np.number):
        raise ArgumentError(f"{name} must be a numeric array of {ndim} dimensions, got shape {array.shape} {array.dtype}")
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        raise ArgumentError(f"{name} contains NaN or infinite values")
    return array.astype(dtype)


def _check_model(model, params):
    if not isinstance(model, RobustDancer):
        raise ArgumentError(f"model must be the RobustDancer of load_released, got {planning.shown(model)}")
    if not isinstance(params, dict) and not hasattr(params, "keys"):
        raise ArgumentError(f"params must be the parameter tree of load_released, got {planning.shown(params)}")


@functools.lru_cache(maxsize=8)
def _forward_program(config: ModelConfig):
    model = RobustDancer(config)
    weights = get_preset("released").objective.loss  # the release's loss: weights, margin and torch's eps
    return jax.jit(lambda params, batch: objective.evaluate_batch(model, {"params": params}, batch, weights))


def released_forward(model: RobustDancer, params, batch: dict) -> dict:
    """The release's training forward in eval mode (`DanceModel.forward` + its loss).

    batch: targets (B, 47, 221) [frames 0..39 the input, 40..46 the target], beats (B, 47) int,
    styles (B, 40, 221) motion exemplar, contexts (B, H, 221) the long-history segment (query,
    keys and values all come from it), style_music / same_style_music / other_style_music
    (B, 40, 32) music exemplar, triplet positive and negative.
    -> {"pred": (B, 7, 221), "loss", "l2_loss", "root_loss", "contact_loss", "triplet_loss"}
    as float32 numpy arrays (the losses 0-d).
    """
    _check_model(model, params)
    if not hasattr(batch, "keys"):
        raise ArgumentError(f"batch must be a dict of arrays ({', '.join(BATCH_KEYS)}), got {planning.shown(batch)}")
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise ArgumentError(f"batch lacks {', '.join(missing)}")
    c = model.config
    arrays = {k: _array(batch, k, 2 if k == "beats" else 3, np.int32 if k == "beats" else np.float32)
              for k in BATCH_KEYS}
    size = len(arrays["targets"])
    shapes = {"targets": (size, c.tokens, c.frame_dim), "beats": (size, c.tokens),
              "styles": (size, c.window, c.frame_dim), "style_music": (size, c.window, c.music_dim),
              "same_style_music": (size, c.window, c.music_dim), "other_style_music": (size, c.window, c.music_dim)}
    for name, shape in shapes.items():
        if arrays[name].shape != shape:
            raise ArgumentError(f"{name} must have shape {shape}, got {arrays[name].shape}")
    history = arrays["contexts"]
    if history.shape[0] != size or history.shape[2] != c.frame_dim or history.shape[1] < c.key_window + c.predict:
        raise ArgumentError(f"contexts must have shape ({size}, H >= {c.key_window + c.predict}, {c.frame_dim}), "
                         f"got {history.shape}")
    sampler_batch = {"motion": arrays["targets"], "beats": arrays["beats"], "motion_exemplar": arrays["styles"],
                     "music_exemplar": arrays["style_music"], "music_positive": arrays["same_style_music"],
                     "music_negative": arrays["other_style_music"], "history": history,
                     "history_mask": np.ones(history.shape[:2], bool)}
    prediction, _, terms = _forward_program(c)(params, sampler_batch)
    out = {"pred": np.asarray(prediction)}
    out.update({name: np.asarray(terms[term]) for name, term in LOSS_NAMES.items()})
    return out


def released_generate(model: RobustDancer, params, seed, beats, music, style) -> np.ndarray:
    """The release's `generate_old(seed, beats, music, style)`: one jitted lax.scan over
    steps = music frames − 39, batched, the history keys built incrementally.

    seed (B, 40, 221) the first frames; beats (B, N) int (the release passes steps + 79 values;
    they cannot reach its output, only their shape is checked); music (B, 39 + steps, 32);
    style (B, 40, 221) the motion exemplar (the release passes the seed).
    Step i generates frame 40 + i from the frames [i, 40 + i), the music window [i, 40 + i) and
    the whole history, and feeds its first predicted frame back unchanged, contacts included.
    -> (B, 40 + steps, 219): the seed and the generated frames without contacts.
    """
    _check_model(model, params)
    c = model.config
    music = _array({"music": music}, "music", 3)
    if music.shape[1] < c.window or music.shape[2] != c.music_dim:
        raise ArgumentError(f"music must have shape (B, >= {c.window}, {c.music_dim}), got {music.shape}")
    batch, music_frames = music.shape[:2]
    beats = np.asarray(beats)
    if beats.ndim != 2 or beats.shape[0] != batch or not np.issubdtype(beats.dtype, np.integer):
        raise ArgumentError(f"beats must be ({batch}, N) integers, got {beats.shape} {beats.dtype}")
    for name, frames in (("seed", seed), ("style", style)):
        frames = _array({name: frames}, name, 3)
        if frames.shape != (batch, c.window, c.frame_dim):
            what = "seed_frames" if name == "seed" else "motion exemplar"
            raise ArgumentError(f"{name}: the {what} must have shape ({batch}, {c.window}, {c.frame_dim}), "
                                f"got {frames.shape}")
    steps = music_frames - (c.window - 1)
    num_frames = c.window + steps  # frame t needs music up to t - 1 only: one frame more than the music
    padded_music = np.concatenate([music, np.zeros((batch, 1, c.music_dim), np.float32)], axis=1)
    padded_beats = np.full((batch, num_frames), c.beat_cap, np.int32)
    kept = min(num_frames, beats.shape[1])
    padded_beats[:, :kept] = beats[:, :kept]
    frames = rollout.rollout(model, {"params": params}, seed, padded_music, padded_beats, style,
                             num_frames=num_frames, chunk_steps=steps)
    return frames[..., :motion.POSE_DIM]


__all__ = ["load_released", "released_forward", "released_generate"]
