"""The latent of each rollout step, and the beat guidance that chooses it (RolloutConfig
.latent_hold_frames, .latent_candidates).

A latent model (ModelConfig.latent_dim) follows one latent draw for `hold` frames
(`step_latent`). With K = latent_candidates > 1 the rollout is guided to the beat: at each draw
it predicts K draws at once and holds the one whose predicted frames slow down most on the
beat context's beats (`beat_dip`), so the dance's kinematic beats fall on the music's; a draw
costs K predictions, the steps between draws one (`guided_prediction`).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rd_jax import motion
from rd_jax.model import ModelConfig
from rd_jax.model.robust_dancer import feedback_frames, latent_draw


def step_latent(config: ModelConfig, rng, generated: int, hold_frames: int, batch: int, scale: float = 1.0):
    """The (batch, latent_dim) latent of the step that generates frame `generated` after the
    seed (0 = the first): one draw (robust_dancer.latent_draw) per `hold_frames` frames from
    `rng`, so that a sampled future is followed for as long as the training's self-fed calls
    followed one, times `scale` (RolloutConfig.latent_scale)."""
    return scale * latent_draw(config, rng, generated // hold_frames, batch)


def candidate_keys(rng, candidates: int) -> list:
    """The keys of a draw's `candidates` latents: `rng` itself (the unguided draw) first."""
    return [rng] + [jax.random.fold_in(rng, k) for k in range(1, candidates)]


def beat_dip(predicted_frames, previous_frame, on_beat):
    """How little a candidate future slows on the music's beats: (B, K, S, 221) predicted frames
    of K candidates after (B, 221) the previous frame, and (B, S) bool beat frames among the S ->
    (B, K) the mean root-relative joint speed of the beat frames over that of all S frames (speed
    of frame s: from frame s - 1 to s, as kinematic beats are found); 0 without a beat among the
    S. Lower is a clearer kinematic beat (a speed minimum) on the music's beat."""
    frames = jnp.concatenate([jnp.broadcast_to(previous_frame[:, None, None], predicted_frames[:, :, :1].shape),
                              predicted_frames], axis=2)
    joints = motion.frames_to_joints(frames)
    relative = joints - joints[..., :1, :]  # the pelvis is joint 0
    speed = jnp.linalg.norm(jnp.diff(relative, axis=2), axis=-1).mean(axis=-1)  # (B, K, S)
    beat = on_beat[:, None].astype(speed.dtype)
    beat_speed = (speed * beat).sum(-1) / jnp.maximum(beat.sum(-1), 1.0)
    return beat_speed / jnp.maximum(speed.mean(-1), 1e-6)


def guided_prediction(config: ModelConfig, predict, window, beats, context, latent_rng, held_latent, t, *,
                      candidates: int, hold: int, scale: float = 1.0):
    """One guided step at frame t (t - window = frames generated so far).

    predict(window, beats, context, latent) -> (N, n, 221) is the model's prediction for N rows
    of inputs (the rows of window, beats and of the context entries with the batch's rows).
    At a latent draw ((t - w) % hold == 0) the `candidates` draws of `latent_rng` are predicted
    at once and the one whose future slows most on the beats (beat_dip over beats[:, w:] == 0)
    is kept; candidate 0, the unguided draw, wins when no beat falls in the predicted frames.
    Between draws, `held_latent`'s prediction. -> ((B, n, 221) prediction, (B, latent) latent).
    """
    batch, w = window.shape[0], config.window

    def draw(_):
        keys = candidate_keys(latent_rng, candidates)
        drawn = jnp.stack([step_latent(config, key, t - w, hold, batch, scale) for key in keys],
                          axis=1)  # (B, K, latent)
        repeated = jax.tree.map(lambda x: jnp.repeat(x, candidates, axis=0) if x.shape[0] == batch else x,
                                (window, beats, context))
        predicted = predict(*repeated, drawn.reshape(batch * candidates, -1))
        predicted = predicted.reshape(batch, candidates, *predicted.shape[1:])
        previous = jax.lax.dynamic_index_in_dim(window, w - 1, axis=1, keepdims=False)
        score = beat_dip(feedback_frames(config, predicted), previous, beats[:, w:] == 0)
        best = jnp.argmin(score, axis=1)  # the first of equals: candidate 0 without a beat
        rows = jnp.arange(batch)
        return predicted[rows, best], drawn[rows, best]

    def keep(_):
        return predict(window, beats, context, held_latent), held_latent

    return jax.lax.cond((t - w) % hold == 0, draw, keep, None)
