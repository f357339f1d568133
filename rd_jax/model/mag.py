"""The Multimodal Adaptation Gate fusing the long-history embedding (SPEC §2).

For each token z and its history row e:
  g = ReLU(W_g [z; e] + b_g),  h = g ⊙ (W_h e) + b_h,
  α = min(‖z‖₂ / (‖h‖₂ + eps) · β, 1),  out = Dropout(LN(z + α h)).
b_h is a learned bias vector (d,). α bounds the history term to β times the token's norm.
"""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model.config import ModelConfig


def _norm(x):
    """‖x‖₂ over the last axis, keepdims, with a zero (not NaN) gradient at x = 0: h is exactly
    zero at the real positions while b_h is at its zero initialisation."""
    squared = jnp.sum(jnp.square(x.astype(jnp.float32)), axis=-1, keepdims=True)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def mag_scale(z, h, beta: float, eps: float):
    """α = min(‖z‖ / (‖h‖ + eps) · β, 1) per token: (..., d), (..., d) -> (..., 1)."""
    z_norm, h_norm = _norm(z), _norm(h)
    return jnp.minimum(z_norm / (h_norm + eps) * beta, 1.0)


class MultimodalAdaptationGate(nn.Module):
    """__call__(z (B, T, d), e (B, T, d), deterministic) -> (B, T, d).

    Rows of e that are zero (the real input positions) get h = b_h: a constant, no history.
    """
    config: ModelConfig

    @nn.compact
    def __call__(self, z, e, *, deterministic: bool):
        c = self.config
        dim = z.shape[-1]
        gate = nn.relu(nn.Dense(dim, dtype=c.compute_dtype, name="gate")(jnp.concatenate([z, e], axis=-1)))
        history = nn.Dense(dim, use_bias=False, dtype=c.compute_dtype, name="history")(e)
        h = gate * history + self.param("history_bias", nn.initializers.zeros, (dim,))
        fused = z + mag_scale(z, h, c.mag_beta, c.mag_eps) * h
        out = nn.LayerNorm(epsilon=c.layer_norm_eps, name="norm")(fused)
        return nn.Dropout(c.dropout)(out, deterministic=deterministic)
