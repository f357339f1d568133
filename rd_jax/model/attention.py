"""Sinusoidal positions, masked softmax and multi-head self-attention."""
from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax.numpy as jnp
import numpy as np


def sinusoidal_positions(length: int, dim: int, zero_first_row: bool = False) -> np.ndarray:
    """(length, dim) float32 table: [p, 2i] = sin(p / 10000^(2i/dim)), [p, 2i+1] = cos(same).

    Computed in float64 and rounded once (float32 arithmetic would differ by up to 4e-6); with
    `zero_first_row` (row 0 all zeros) it is bitwise the release's frozen tables.
    """
    position = np.arange(length, dtype=np.float64)[:, None]
    frequency = np.power(10000.0, -np.arange(0, dim, 2, dtype=np.float64) / dim)
    table = np.zeros((length, dim), dtype=np.float64)
    table[:, 0::2] = np.sin(position * frequency)
    table[:, 1::2] = np.cos(position * frequency[: dim // 2])
    if zero_first_row:
        table[0] = 0.0
    return table.astype(np.float32)


def masked_softmax(scores, mask=None, axis=-1):
    """Softmax of `scores` over `axis` restricted to entries where `mask` is True.

    Masked entries get exactly zero weight; a row with no valid entry gets all zeros (not
    NaN), so attention over an empty history contributes nothing. Computed in float32.
    """
    scores = scores.astype(jnp.float32)
    if mask is None:
        return nn.softmax(scores, axis=axis)
    scores = jnp.where(mask, scores, -jnp.inf)
    peak = jnp.max(scores, axis=axis, keepdims=True)
    peak = jnp.where(jnp.isfinite(peak), peak, 0.0)
    weights = jnp.where(mask, jnp.exp(scores - peak), 0.0)
    total = jnp.sum(weights, axis=axis, keepdims=True)
    return weights / jnp.where(total > 0, total, 1.0)


class MultiHeadSelfAttention(nn.Module):
    """Scaled dot-product self-attention with one fused QKV projection.

    __call__(x (B, T, d), key_mask (B, T) bool or None) -> (B, T, d). Heads are `head_dim`
    wide (0: d / num_heads), so the attention is num_heads · head_dim wide, which need not be
    d (the release's music encoder: 8 heads of 64 on a 200-d stream). The qkv kernel's columns
    are [q | k | v], each head-major; the output projection reads the heads concatenated.
    """
    num_heads: int
    dtype: Any = jnp.float32
    head_dim: int = 0

    @nn.compact
    def __call__(self, x, key_mask=None):
        batch, length, dim = x.shape
        head_dim = self.head_dim or dim // self.num_heads
        width = self.num_heads * head_dim
        qkv = nn.Dense(3 * width, dtype=self.dtype, name="qkv")(x)
        # (3, B, heads, T, head_dim): heads ahead of time, so both products are plain batched
        # matmuls; contracting against time-major values ("bhqk,bkhc->bqhc") ran at 5 GFLOP/s
        # on CPU, a fifth of the bundled model's training step (experiments/profile_train.py).
        q, k, v = jnp.transpose(qkv.reshape(batch, length, 3, self.num_heads, head_dim), (2, 0, 3, 1, 4))
        # A true division by √head_dim (in float32), as the release computes it.
        scores = jnp.einsum("bhqc,bhkc->bhqk", q, k) / np.sqrt(head_dim)
        mask = None if key_mask is None else key_mask[:, None, None, :]
        weights = masked_softmax(scores, mask).astype(v.dtype)
        out = jnp.einsum("bhqk,bhkc->bhqc", weights, v)
        return nn.Dense(dim, dtype=self.dtype, name="out")(jnp.swapaxes(out, 1, 2).reshape(batch, length, width))
