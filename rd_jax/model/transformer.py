"""The Transformer block shared by the style encoders and the generator (SPEC §2).

Each sub-layer is `x + norm(Dropout(F(x)))`: the residual stream itself is not normalised.
The norm is a plain affine LN (encoders, and the generator under fusion "mt") or a CLN
conditioned on the style vector (the generator under fusion "cln"). Attention heads are
`head_dim` wide (0: d / num_heads).
"""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model.attention import MultiHeadSelfAttention
from rd_jax.model.cln import ConditionalLayerNorm
from rd_jax.model.dropout import Dropout


class TransformerBlock(nn.Module):
    """__call__(x (B, T, d), condition (B, c) or None, key_mask (B, T) or None) -> (B, T, d).

    `condition` is required when `conditional` (CLN) and ignored otherwise.
    """
    num_heads: int
    ffn_dim: int
    dropout: float
    conditional: bool = False
    cln_hidden_dim: int = 0
    epsilon: float = 1e-5
    dtype: Any = jnp.float32
    head_dim: int = 0
    cln_affine_norm: bool = False
    fast_variance: bool = True

    def norm(self, y, condition, name):
        if self.conditional:
            return ConditionalLayerNorm(self.cln_hidden_dim, self.epsilon, self.dtype, self.cln_affine_norm,
                                        self.fast_variance, name=name)(y, condition)
        return nn.LayerNorm(epsilon=self.epsilon, use_fast_variance=self.fast_variance, name=name)(y)

    @nn.compact
    def __call__(self, x, condition=None, key_mask=None, *, deterministic: bool):
        if self.conditional and condition is None:
            raise ValueError("a CLN Transformer block needs a condition vector")
        dim = x.shape[-1]
        drop = Dropout(self.dropout)
        y = MultiHeadSelfAttention(self.num_heads, self.dtype, self.head_dim, name="attention")(x, key_mask)
        x = x + self.norm(drop(y, deterministic=deterministic), condition, "attention_norm")
        y = nn.Dense(self.ffn_dim, dtype=self.dtype, name="ffn_in")(x)
        y = nn.Dense(dim, dtype=self.dtype, name="ffn_out")(nn.relu(y))
        return x + self.norm(drop(y, deterministic=deterministic), condition, "ffn_norm")
