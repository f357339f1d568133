"""The long-history motion encoder (SPEC §2, paper §"Long-history Motion Encoder").

A key summarises m = key_window consecutive history frames, its value is the embedding of the
n = predict frames that follow them, and the query summarises the last m frames of the current
input. With VALID convolutions of receptive field m, key j is simply output j of CNN_k run over
the whole history (so the paper's average pooling is over a single position), and the rollout
can add one key per generated frame by running CNN_k on the newest m frames only.

All shapes are fixed by the buffer capacity: invalid (not yet generated) frames are excluded by a
mask, so attention over a buffer with an invalid tail equals attention over the cropped history.
Frames are conditioned one by one (rd_jax.model.conditioning.history_input), so a key or
value never depends on frames outside its own window.
"""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model import conditioning
from rd_jax.model.attention import masked_softmax
from rd_jax.model.config import ModelConfig


def history_key_mask(frame_mask, key_window: int, predict: int):
    """(B, T) bool frame validity -> (B, T - key_window + 1) bool key validity.

    Key j is valid iff its frames [j, j + key_window) and its value frames
    [j + key_window, j + key_window + predict) all exist and are valid.
    """
    span = key_window + predict
    num_keys = frame_mask.shape[1] - key_window + 1
    valid = jnp.pad(frame_mask.astype(jnp.int32), ((0, 0), (1, span)))  # frames past the end: invalid
    count = jnp.cumsum(valid, axis=1)
    return (count[:, span:span + num_keys] - count[:, :num_keys]) == span


class ConvSummary(nn.Module):
    """CNN_q / CNN_k: Conv1d(kernel k_i, no bias, VALID) -> ReLU, for each kernel size.

    (B, T, frame_dim) -> (B, T - key_window + 1, d); output j sees frames [j, j + key_window).
    """
    dim: int
    kernels: tuple
    dtype: jnp.dtype = jnp.float32

    @nn.compact
    def __call__(self, frames):
        x = frames
        for i, kernel in enumerate(self.kernels):
            x = nn.relu(nn.Conv(self.dim, (kernel,), padding="VALID", use_bias=False,
                                dtype=self.dtype, name=f"conv_{i}")(x))
        return x


class LongHistoryEncoder(nn.Module):
    config: ModelConfig

    def setup(self):
        c = self.config
        self.query_cnn = ConvSummary(c.model_dim, c.history_conv_kernels, c.compute_dtype)
        self.key_cnn = ConvSummary(c.model_dim, c.history_conv_kernels, c.compute_dtype)
        # CNN_V: a per-frame (kernel 1) embedding, so value rows can be gathered per key.
        self.value_embed = nn.Dense(c.model_dim, dtype=c.compute_dtype)

    def keys(self, frames):
        """(B, T, frame_dim) -> (B, T - key_window + 1, d); key j covers frames [j, j + m)."""
        return self.key_cnn(conditioning.history_input(self.config, frames))

    def frame_values(self, frames):
        """(B, T, frame_dim) -> (B, T, d); key j's value V_j is rows [j + m, j + m + n)."""
        return self.value_embed(conditioning.history_input(self.config, frames))

    def query(self, motion_window):
        """(B, W, frame_dim) -> (B, d) from the last key_window frames."""
        recent = conditioning.history_input(self.config, motion_window[:, -self.config.key_window:])
        return self.query_cnn(recent)[:, 0]

    def attend(self, query, keys, frame_values, key_mask):
        """E_hist = Σ_j a_j V_j with a = softmax_j(q · k_j) over valid keys (no 1/√d scaling).

        query (B, d), keys (B, K, d), frame_values (B, T, d) with K = T - m + 1, key_mask (B, K)
        -> (B, n, d). Row i is Σ_j a_j frame_values[j + m + i], computed as n shifted copies of
        the weights against the frame values, so no (B, K, n, d) value tensor is built.
        """
        c = self.config
        num_frames = frame_values.shape[1]
        scores = jnp.einsum("bd,bkd->bk", query, keys)
        weights = masked_softmax(scores, key_mask)
        # weights_at[:, i, t] = a_{t - m - i}: weight of frame t as row i of some key's value.
        # Keys whose value would run past the buffer are masked, so cropping drops only zeros.
        padded = jnp.pad(weights, ((0, 0), (c.key_window + c.predict, 0)))
        weights_at = jnp.stack([padded[:, c.predict - i: c.predict - i + num_frames]
                                for i in range(c.predict)], axis=1)
        return jnp.einsum("bnt,btd->bnd", weights_at.astype(frame_values.dtype), frame_values)
