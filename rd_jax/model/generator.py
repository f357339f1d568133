"""The motion generator G (SPEC §2): a Transformer over the padded window predicting n frames.

Tokens: the w input frames padded to L = w + n by repeating the last frame, conditioned
(rd_jax.model.conditioning: root x, z relative to the last frame, standardised) and embedded as
Dense(frame) + sinusoidal position + padding embedding (0 real, 1 padded) + beat
time-to-arrival embedding (frames to the next beat, clipped to [0, beat_cap]).
Style enters every sub-layer through CLN (fusion "cln"), or as extra tokens appended to the
motion tokens of a plain-LN Transformer (fusion "mt"). The long-history embedding enters
through the MAG after layer `mag_after_layer`; only the n padded positions carry its rows.
The head's output, times the motion std when inputs are standardised, is added to the last
input frame (`residual_on_last_frame`; in the heading frame, and some channels stated instead,
with `heading_frame` / `absolute_outputs`: rd_jax.model.conditioning.prediction).

The release's variants (SPEC §2b, rd_jax.model.config): the token embedding may be shared with
the motion exemplar and history values, the sinusoid's row 0 zero, the beat embedding looked up
and discarded, the history rows given for all L tokens, and the MAG fed a second, acoustic
input: the output of the last of `acoustic_layers` plain blocks, each applied to the token
embedding.
"""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model import conditioning
from rd_jax.model.attention import sinusoidal_positions
from rd_jax.model.config import ModelConfig
from rd_jax.model.dropout import Dropout
from rd_jax.model.mag import MultimodalAdaptationGate
from rd_jax.model.transformer import TransformerBlock


def pad_window(motion_window, predict: int):
    """(B, W, F) -> (B, W + predict, F): the last frame repeated `predict` times."""
    last = jnp.repeat(motion_window[:, -1:], predict, axis=1)
    return jnp.concatenate([motion_window, last], axis=1)


class Generator(nn.Module):
    config: ModelConfig
    shared_embed: nn.Module | None = None  # the token embedding when it is shared

    def block(self, name, conditional):
        c = self.config
        return TransformerBlock(c.num_heads, c.ffn_dim, c.dropout, conditional, c.cln_hidden_dim, c.layer_norm_eps,
                                c.compute_dtype, c.release.head_dim, c.release.cln_affine_norm,
                                not c.release.precise_layer_norm, name=name)

    @nn.compact
    def __call__(self, motion_window, beats, style, history_embedding, *, deterministic: bool):
        """
        motion_window (B, W, F), beats (B, L) int frames-to-next-beat, style (B, d) for "cln" or
        (B, S, d) style tokens for "mt", history_embedding (B, n, d) rows of the padded tokens
        or (B, L, d) rows of all tokens, or None -> (B, n, F).
        """
        c = self.config
        batch, window, _ = motion_window.shape
        if window != c.window or beats.shape[1] != c.tokens:
            raise ValueError(f"generator expects a {c.window}-frame window and {c.tokens} beat values, "
                             f"got {motion_window.shape} and {beats.shape}")
        if (history_embedding is not None) != c.use_long_history:
            raise ValueError(f"use_long_history={c.use_long_history} but history_embedding is "
                             f"{'missing' if history_embedding is None else 'given'}")
        padded = pad_window(motion_window, c.predict)
        is_padded = (jnp.arange(c.tokens) >= c.window).astype(jnp.int32)
        embed = self.shared_embed
        if embed is None:
            embed = nn.Dense(c.model_dim, dtype=c.compute_dtype, name="embed")
        beat = nn.Embed(c.beat_rows, c.model_dim, name="beat_embedding")(jnp.clip(beats, 0, c.beat_cap))
        x = (embed(conditioning.window_input(c, padded))
             + sinusoidal_positions(c.tokens, c.model_dim, c.release.zero_first_position)
             + nn.Embed(c.release.padding_table_rows, c.model_dim, name="padding_embedding")(is_padded))
        if c.release.use_beat_embedding:
            x = x + beat
        x = Dropout(c.dropout)(x, deterministic=deterministic)
        acoustic = None
        if c.release.acoustic_layers:  # every block sees the embedding; only the last one's output is used
            acoustic = [self.block(f"acoustic_{i}", False)(x, deterministic=deterministic)
                        for i in range(c.release.acoustic_layers)][-1]
        conditional = c.fusion == "cln"
        if not conditional:
            x = jnp.concatenate([x, style.astype(x.dtype)], axis=1)
        if c.use_long_history:
            # Zero rows for the w real positions unless given (and for any style tokens).
            rows_before = jnp.zeros((batch, c.tokens - history_embedding.shape[1], c.model_dim),
                                    history_embedding.dtype)
            rows_after = jnp.zeros((batch, x.shape[1] - c.tokens, c.model_dim), history_embedding.dtype)
            history_rows = jnp.concatenate([rows_before, history_embedding, rows_after], axis=1)
        for layer in range(c.generator_layers):
            x = self.block(f"block_{layer}", conditional)(x, style if conditional else None,
                                                          deterministic=deterministic)
            if c.use_long_history and layer + 1 == c.mag_after_layer:
                x = MultimodalAdaptationGate(c, name="mag")(x, history_rows, acoustic, deterministic=deterministic)
        # With the residual, a zero-initialised head makes a fresh model predict "no change"
        # instead of random offsets of order one that training would first have to cancel.
        head_init = nn.initializers.zeros if c.residual_on_last_frame else nn.linear.default_kernel_init
        out = nn.Dense(c.frame_dim, dtype=c.compute_dtype, kernel_init=head_init,
                       name="head")(x[:, c.window:c.tokens])
        out = out.astype(jnp.float32) * conditioning.output_scale(c)
        if c.residual_on_last_frame:
            out = conditioning.prediction(c, out, padded.astype(jnp.float32))
        return out
