"""Autoregressive rollout (SPEC §4) as a jitted `lax.scan` over generated frames.

Step t (t ≥ w = 40) generates frames [t, t + stride) from: the input frames [t − 40, t), the
beat context [t − 40, t + 7), the music exemplar window [t − 40, t) (the 40 frames before the
frame being generated, aligned with the input frames as in paired training and the release's
generate_old; re-encoded each step unless a fixed exemplar is given), the motion style
exemplar (encoded once) and the whole history [0, t). The predicted frames are fed back as
they are, or with their rotations re-orthonormalised (`orthonormalize_feedback`, the default;
the release feeds back its raw prediction).

The history lives in fixed-capacity buffers (frames, keys, per-frame values) with a validity
mask, so every step has the same shapes: a step embeds only its new frames and computes only
the keys whose 10-frame window ends in them, instead of re-running CNN_k over the past.
Capacities round up to buckets of `chunk_steps` steps, so songs of similar length share one
compiled program; the scan runs in chunks of that many steps, a progress bar between them.

The settings (rd_jax.rollout_config.RolloutConfig) are read here alone: new frames are
corrected before they are stored and fed back (generation.corrections), a latent is drawn or
chosen by beat guidance (generation.guidance), dropout sampling uses the caller's key or key 0.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rd_jax import motion
from rd_jax.generation import corrections, guidance
from rd_jax.model import ModelConfig, RobustDancer
from rd_jax.model.robust_dancer import feedback_frames
from rd_jax.progress import progress_bar
from rd_jax.rollout_config import RolloutConfig

CHUNK_STEPS = 100  # steps per compiled chunk; buffer capacities round up to buckets of it

def step_count(num_frames: int, window: int, stride: int) -> int:
    """Steps needed to extend a `window`-frame seed to `num_frames` frames."""
    return -(-(num_frames - window) // stride)


def buffer_capacity(steps: int, window: int, stride: int) -> int:
    """Frames the buffers hold after `steps` steps (the last step may run past the song)."""
    return window + steps * stride


@functools.lru_cache(maxsize=32)
def _chunk_program(config: ModelConfig, stride: int, chunk_steps: int, stochastic: bool, fixed_music: bool,
                   settings: RolloutConfig = RolloutConfig()):
    """jit of one chunk of `chunk_steps` steps: (params, state, inputs, first_t) -> state."""
    # the dropout rate is no parameter: sampling may use another rate than training did
    model = RobustDancer(dataclasses.replace(config, dropout=settings.sampling_dropout)
                         if settings.sampling_dropout else config)
    limits = corrections.joint_limits(config, settings.joint_limit_sigmas)
    w, m, n = config.window, config.key_window, config.predict

    def apply(params, method, *args, rng=None, **kwargs):
        """A model method that takes `deterministic`: dropout on when an rng is given."""
        if rng is None:
            return model.apply(params, *args, True, method=method, **kwargs)
        return model.apply(params, *args, False, method=method, rngs={"dropout": rng}, **kwargs)

    candidates, hold, scale = settings.latent_candidates, settings.latent_hold_frames, settings.latent_scale

    def step(params, inputs, state, t):
        frames, keys, values, latent_rng = state["frames"], state["keys"], state["values"], inputs["latent_rng"]
        rng = jax.random.fold_in(inputs["rng"], t) if stochastic else None
        window = jax.lax.dynamic_slice_in_dim(frames, t - w, w, axis=1)
        beats = jax.lax.dynamic_slice_in_dim(inputs["beats"], t - w, w + n, axis=1)
        if fixed_music:
            music_term = inputs["music_term"]
        else:
            music_window = jax.lax.dynamic_slice_in_dim(inputs["music"], t - w, w, axis=1)
            music_term = apply(params, RobustDancer.music_style_term, music_window, rng=rng)[0]
        # the history buffers, with the frames not yet generated masked out
        frame_mask = (jnp.arange(frames.shape[1]) < t)[None]
        context = model.apply(params, music_term + inputs["motion_term"], keys, values, frame_mask,
                              method=RobustDancer.assemble_context)

        def predict(window, beats, context, latent):
            return apply(params, RobustDancer.predict, window, beats, context, rng=rng, latent=latent)

        if candidates > 1:
            predicted, latent = guidance.guided_prediction(config, predict, window, beats, context, latent_rng,
                                                           state["latent"], t, candidates=candidates, hold=hold,
                                                           scale=scale)
            state = {**state, "latent": latent}
        else:
            latent = (guidance.step_latent(config, latent_rng, t - w, hold, len(window), scale)
                      if config.latent_dim else None)
            predicted = predict(window, beats, context, latent)
        new_frames = feedback_frames(config, predicted[:, :stride]).astype(frames.dtype)
        previous = jax.lax.dynamic_index_in_dim(frames, t - 1, axis=1, keepdims=False)
        new_frames = corrections.constrain_frames(
            new_frames, previous, inputs["floor"], ground=settings.ground, plant_feet=settings.plant_feet,
            upright_deg=settings.upright_deg, limits=limits, plant_floor_feet=settings.plant_floor_feet)
        frames = jax.lax.dynamic_update_slice_in_dim(frames, new_frames, t, axis=1)
        if config.use_long_history:
            # The keys whose window [j, j + m) ends in a new frame: j = t − m + 1 … t + stride − m.
            recent = jax.lax.dynamic_slice_in_dim(frames, t - m + 1, m + stride - 1, axis=1)
            keys = jax.lax.dynamic_update_slice_in_dim(
                keys, model.apply(params, recent, method=RobustDancer.history_keys).astype(keys.dtype), t - m + 1,
                axis=1)
            values = jax.lax.dynamic_update_slice_in_dim(
                values, model.apply(params, new_frames, method=RobustDancer.history_frame_values).astype(values.dtype),
                t, axis=1)
        return {**state, "frames": frames, "keys": keys, "values": values}

    @functools.partial(jax.jit, donate_argnums=1)  # the buffers are updated in place
    def run_chunk(params, state, inputs, first_t):
        steps = first_t + stride * jnp.arange(chunk_steps)
        state, _ = jax.lax.scan(lambda s, t: (step(params, inputs, s, t), None), state, steps)
        return state

    return run_chunk


@functools.lru_cache(maxsize=32)
def _start_program(config: ModelConfig, capacity: int, fixed_music: bool):
    """jit of (params, seed, motion exemplar, fixed music exemplar) -> (initial state, style terms)."""
    model = RobustDancer(config)

    @jax.jit
    def start(params, seed, motion_exemplar, music_exemplar):
        batch, window, _ = seed.shape
        frames = jnp.zeros((batch, capacity, config.frame_dim), jnp.float32).at[:, :window].set(seed)
        state = {"frames": frames, "keys": jnp.zeros((batch, 0, 0)), "values": jnp.zeros((batch, 0, 0))}
        if config.use_long_history:
            seed_keys = model.apply(params, seed, method=RobustDancer.history_keys)
            seed_values = model.apply(params, seed, method=RobustDancer.history_frame_values)
            d = seed_keys.shape[-1]
            keys = jnp.zeros((batch, capacity - config.key_window + 1, d), jnp.float32)
            values = jnp.zeros((batch, capacity, d), jnp.float32)
            state["keys"] = jax.lax.dynamic_update_slice_in_dim(keys, seed_keys.astype(jnp.float32), 0, axis=1)
            state["values"] = jax.lax.dynamic_update_slice_in_dim(values, seed_values.astype(jnp.float32), 0, axis=1)
        terms = {"motion_term": model.apply(params, motion_exemplar, method=RobustDancer.motion_style_term)}
        if fixed_music:
            terms["music_term"] = model.apply(params, music_exemplar, method=RobustDancer.music_style_term)[0]
        return state, terms

    return start


def _check(name, array, shape):
    array = np.asarray(array)
    if array.shape != shape:
        raise ValueError(f"rollout: {name} must have shape {shape}, got {array.shape}")
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        raise ValueError(f"rollout: {name} contains NaN or infinite values")
    return array


class RolloutRun(NamedTuple):
    """A prepared rollout: call `run_chunk(params, state, inputs, t)` for each t in chunk_starts
    (or iterate `frames`)."""
    run_chunk: Callable
    state: dict
    inputs: dict
    chunk_starts: tuple
    steps: int
    lengths: np.ndarray  # (B,) frames of each dance
    chunk_steps: int

    def frames(self, params, progress: bool = False):
        """Run every chunk, yielding (first, (B, F, 221) frames [first, first + F)) on the host:
        the seed, then each chunk's new frames (up to the longest dance; zeros past each dance's
        length). Each chunk's frames are yielded while the next chunk runs, so what the caller
        does with them (drawing, encoding) overlaps the rollout."""
        end = int(self.lengths.max())
        bounds = self.chunk_starts + (end,)
        state = self.state
        ready = (0, self._host_frames(state, 0, bounds[0]))
        with progress_bar(total=self.steps, enabled=progress, desc="rollout", unit="step") as bar:
            for chunk, first_t in enumerate(self.chunk_starts):
                state = self.run_chunk(params, state, self.inputs, jnp.int32(first_t))  # dispatched, not waited for
                yield ready
                ready = (first_t, self._host_frames(state, first_t, min(bounds[chunk + 1], end)))
                bar.update(min(self.chunk_steps, self.steps - chunk * self.chunk_steps))
        yield ready

    def _host_frames(self, state, start: int, stop: int) -> np.ndarray:
        """(B, stop - start, 221) frames of the state (waiting for its chunk), cut on the host
        (no program per length) and copied before the next chunk reuses the buffer."""
        frames = np.asarray(state["frames"])[:, start:stop].copy()
        frames[np.arange(start, stop)[None] >= self.lengths[:, None]] = 0.0
        return frames


def prepare_rollout(model: RobustDancer, params, seed_frames, music_features, frames_to_next_beat,
                    motion_exemplar, num_frames=None, *, stride: int = 1, rng=None, music_exemplar=None,
                    chunk_steps: int = CHUNK_STEPS, settings: RolloutConfig = RolloutConfig()) -> RolloutRun:
    """Validate the inputs, pad them to the bucketed capacity and build the initial state.

    Arguments as for `rollout`.
    """
    config = model.config
    w, n = config.window, config.predict
    if rng is None and settings.dropout_sampling:
        rng = jax.random.key(0)
    if not 1 <= stride <= n:
        raise ValueError(f"rollout: stride must be in 1..{n}, got {stride}")
    settings.check_model(config)
    music_features = np.asarray(music_features, np.float32)
    if music_features.ndim != 3:
        raise ValueError(f"rollout: music_features must be (B, T, {config.music_dim}), got {music_features.shape}")
    batch, song_frames = music_features.shape[:2]
    _check("music_features", music_features, (batch, song_frames, config.music_dim))
    seed_frames = _check("seed_frames", seed_frames, (batch, w, config.frame_dim)).astype(np.float32)
    motion_exemplar = _check("motion_exemplar", motion_exemplar, (batch, w, config.frame_dim)).astype(np.float32)
    beats = _check("frames_to_next_beat", frames_to_next_beat, (batch, song_frames)).astype(np.int32)
    if music_exemplar is not None:
        music_exemplar = _check("music_exemplar", music_exemplar, (batch, w, config.music_dim)).astype(np.float32)
    lengths = np.broadcast_to(np.asarray(song_frames if num_frames is None else num_frames, np.int64), (batch,))
    if lengths.min() <= w or lengths.max() > song_frames:
        raise ValueError(f"rollout: num_frames must be in ({w}, {song_frames}], got {lengths.tolist()}")

    steps = step_count(int(lengths.max()), w, stride)
    bucket_steps = -(-steps // chunk_steps) * chunk_steps
    capacity = buffer_capacity(bucket_steps, w, stride)
    # Past its end a song has no beat (cap) and silent music; frames generated there are dropped.
    beats_padded = np.full((batch, capacity + n), config.beat_cap, np.int32)
    for b, length in enumerate(lengths):
        beats_padded[b, :length] = np.clip(beats[b, :length], 0, config.beat_cap)
    music_padded = np.zeros((batch, capacity, config.music_dim), np.float32)
    kept = min(song_frames, capacity)
    music_padded[:, :kept] = music_features[:, :kept]

    fixed_music = music_exemplar is not None
    if not fixed_music:
        music_exemplar = np.zeros((batch, w, config.music_dim), np.float32)  # unused placeholder
    state, terms = _start_program(config, capacity, fixed_music)(params, seed_frames, motion_exemplar, music_exemplar)
    if settings.latent_candidates > 1:
        state["latent"] = jnp.zeros((batch, config.latent_dim), jnp.float32)  # drawn at the first step
    floor = motion.frames_to_joints(seed_frames.astype(np.float64))[..., 1].min(axis=(1, 2))  # (B,)
    key = jax.random.key(0) if rng is None else rng
    # latents come from their own stream: the dropout keys are fold_in(key, t) for t >= 40
    inputs = {"beats": jnp.asarray(beats_padded), "music": jnp.asarray(music_padded),
              "floor": jnp.asarray(floor, jnp.float32), "rng": key, "latent_rng": jax.random.fold_in(key, 0), **terms}
    chunk_starts = tuple(w + chunk * chunk_steps * stride for chunk in range(bucket_steps // chunk_steps))
    program = _chunk_program(config, stride, chunk_steps, rng is not None, fixed_music,
                             settings.program_settings(rng is not None))
    return RolloutRun(program, state, inputs, chunk_starts, steps, lengths, chunk_steps)


def compile_rollout(model: RobustDancer, params, seed_frames, music_features, frames_to_next_beat,
                    motion_exemplar, num_frames=None, *, stride: int = 1, rng=None, music_exemplar=None,
                    chunk_steps: int = CHUNK_STEPS, settings: RolloutConfig = RolloutConfig()) -> None:
    """Compile the programs `rollout` runs for arguments of these shapes and settings (their
    values do not matter), and run none of its steps: a `rollout` call with such arguments then
    starts at once, JAX keeping what was compiled. Arguments as for `rollout`."""
    run = prepare_rollout(model, params, seed_frames, music_features, frames_to_next_beat, motion_exemplar,
                          num_frames, stride=stride, rng=rng, music_exemplar=music_exemplar, chunk_steps=chunk_steps,
                          settings=settings)
    run.run_chunk.lower(params, run.state, run.inputs, jnp.int32(run.chunk_starts[0])).compile()


def rollout(model: RobustDancer, params, seed_frames, music_features, frames_to_next_beat, motion_exemplar,
            num_frames=None, *, stride: int = 1, rng=None, music_exemplar=None, chunk_steps: int = CHUNK_STEPS,
            settings: RolloutConfig = RolloutConfig(), progress: bool = False) -> np.ndarray:
    """Generate B dances (B songs, or B samples of one song with its inputs repeated) at once.

    Args:
      model, params: a RobustDancer and its variables ({"params": ...}).
      seed_frames: (B, 40, 221) seed motion; it is the first 40 output frames.
      music_features: (B, T, 32) per-frame music features over each whole (padded) song.
      frames_to_next_beat: (B, T) int, from the music beats (capped like in training).
      motion_exemplar: (B, 40, 221) motion style exemplar, encoded once.
      num_frames: int or (B,) ints, 40 < num_frames ≤ T: each dance's length (default T).
      stride: frames kept from each step's 7 predicted frames (1 = SPEC default).
      rng: a jax PRNG key to sample with dropout on in the music encoder and generator at every
        step (the motion exemplar stays deterministic); None = key 0 with settings.dropout_sampling,
        else deterministic.
      music_exemplar: (B, 40, 32) fixed music exemplar; None = the music [t − 40, t) of each
        step's input frames.
      chunk_steps: bucket size (steps) of the compiled program; one progress update per chunk.
      settings: the corrections, latent guidance and dropout sampling of the module docstring
        (RolloutConfig); its beat_source names the events `frames_to_next_beat` was built from.
      progress: show a progress bar (on a terminal).
    Returns:
      (B, max(num_frames), 221) float32 frames, seed first; zeros past each dance's length.
    """
    run = prepare_rollout(model, params, seed_frames, music_features, frames_to_next_beat, motion_exemplar,
                          num_frames, stride=stride, rng=rng, music_exemplar=music_exemplar, chunk_steps=chunk_steps,
                          settings=settings)
    return np.concatenate([frames for _, frames in run.frames(params, progress)], axis=1)
