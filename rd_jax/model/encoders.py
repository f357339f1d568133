"""Music and motion style encoders E_M and E_X (SPEC §2): Transformers over 40-frame exemplars."""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model.attention import sinusoidal_positions
from rd_jax.model.config import ModelConfig
from rd_jax.model.dropout import Dropout
from rd_jax.model.transformer import TransformerBlock


def pool_style(tokens, pooling: str):
    """(B, W, d) encoder output -> (B, d) style vector: mean over time, or the first token."""
    if pooling == "mean":
        return jnp.mean(tokens, axis=1)
    if pooling == "first":
        return tokens[:, 0]
    raise ValueError(f"unknown style pooling {pooling!r}")


class StyleEncoder(nn.Module):
    """Dense embedding + sinusoidal position + plain-LN Transformer blocks.

    __call__(exemplar (B, W, input_dim), deterministic) -> (B, W, config.model_dim) tokens; a
    final projection maps `dim` to model_dim when the encoder is narrower (the release's E_M).
    `shared_embed`: a Dense owned by the caller (shared_frame_embedding) instead of its own.
    """
    config: ModelConfig
    dim: int
    num_heads: int
    ffn_dim: int
    num_layers: int
    head_dim: int = 0
    shared_embed: nn.Module | None = None

    @nn.compact
    def __call__(self, exemplar, *, deterministic: bool):
        c = self.config
        length = exemplar.shape[1]
        embed = self.shared_embed
        if embed is None:
            embed = nn.Dense(self.dim, dtype=c.compute_dtype, name="embed")
        x = embed(exemplar) + sinusoidal_positions(length, self.dim, c.release.zero_first_position)
        x = Dropout(c.dropout)(x, deterministic=deterministic)
        for layer in range(self.num_layers):
            x = TransformerBlock(self.num_heads, self.ffn_dim, c.dropout, epsilon=c.layer_norm_eps,
                                 dtype=c.compute_dtype, head_dim=self.head_dim,
                                 fast_variance=not c.release.precise_layer_norm, name=f"block_{layer}")(
                x, deterministic=deterministic)
        if self.dim != c.model_dim:
            x = nn.Dense(c.model_dim, dtype=c.compute_dtype, name="project")(x)
        return x


def music_style_encoder(config: ModelConfig, name: str = "music_encoder") -> StyleEncoder:
    return StyleEncoder(config, config.music_encoder_dim, config.music_encoder_heads,
                        config.music_encoder_ffn_dim, config.music_encoder_layers,
                        config.release.music_encoder_head_dim, name=name)


def motion_style_encoder(config: ModelConfig, shared_embed=None, name: str = "motion_encoder") -> StyleEncoder:
    return StyleEncoder(config, config.model_dim, config.num_heads, config.ffn_dim,
                        config.motion_encoder_layers, config.release.head_dim, shared_embed, name=name)
