"""Conditional layer normalisation (SPEC §2): norm(y) ⊙ (γ + Δγ(H)) + (β + Δβ(H))."""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp


class ConditionalLayerNorm(nn.Module):
    """Layer norm whose affine is shifted by MLPs of a per-sample condition vector.

    __call__(x (B, T, d), condition (B, c)) -> (B, T, d); Δγ and Δβ are (B, d), broadcast over
    time. The MLPs' last layers start at zero, so a fresh CLN is exactly a plain LN.
    `affine_norm`: norm is an affine LN with its own learned scale and bias (the release's
    LayerNorm followed by a separate ScaleOffset: the same function with one extra affine).
    """
    hidden_dim: int
    epsilon: float = 1e-5
    dtype: Any = jnp.float32
    affine_norm: bool = False
    fast_variance: bool = True

    def delta(self, condition, dim, name):
        hidden = nn.relu(nn.Dense(self.hidden_dim, dtype=self.dtype, name=f"{name}_hidden")(condition))
        return nn.Dense(dim, dtype=self.dtype, kernel_init=nn.initializers.zeros, name=f"{name}_out")(hidden)

    @nn.compact
    def __call__(self, x, condition):
        dim = x.shape[-1]
        gamma = self.param("gamma", nn.initializers.ones, (dim,))
        beta = self.param("beta", nn.initializers.zeros, (dim,))
        delta_gamma = self.delta(condition, dim, "delta_gamma")[:, None, :]
        delta_beta = self.delta(condition, dim, "delta_beta")[:, None, :]
        normed = nn.LayerNorm(epsilon=self.epsilon, use_scale=self.affine_norm, use_bias=self.affine_norm,
                              use_fast_variance=self.fast_variance, name="norm")(x)
        return normed * (gamma + delta_gamma) + (beta + delta_beta)
