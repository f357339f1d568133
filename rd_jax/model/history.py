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

The release's variants (SPEC §2b): the value embedding may be the shared token embedding, the
query may come from the history's last frames, and the w real tokens may get the value of a
zero frame as their rows (`history_rows="all"`).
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


def last_valid_frames(frames, frame_mask, count: int):
    """(B, T, F) frames whose valid ones (B, T) bool form a prefix -> (B, count, F), the last
    `count` valid frames of each sample."""
    valid = jnp.sum(frame_mask.astype(jnp.int32), axis=1)
    index = jnp.maximum(valid[:, None] - count + jnp.arange(count), 0)
    return jnp.take_along_axis(frames, index[:, :, None], axis=1)


class LongHistoryEncoder(nn.Module):
    config: ModelConfig
    shared_value_embed: nn.Module | None = None  # the token embedding when it is shared

    def setup(self):
        c = self.config
        self.query_cnn = ConvSummary(c.model_dim, c.history_conv_kernels, c.compute_dtype)
        self.key_cnn = ConvSummary(c.model_dim, c.history_conv_kernels, c.compute_dtype)
        if self.shared_value_embed is None:
            # CNN_V: a per-frame (kernel 1) embedding, so value rows can be gathered per key.
            self.value_embed = nn.Dense(c.model_dim, dtype=c.compute_dtype)

    def _value_embed(self, frames):
        embed = self.value_embed if self.shared_value_embed is None else self.shared_value_embed
        return embed(conditioning.history_input(self.config, frames))

    def keys(self, frames):
        """(B, T, frame_dim) -> (B, T - key_window + 1, d); key j covers frames [j, j + m)."""
        return self.key_cnn(conditioning.history_input(self.config, frames))

    def frame_values(self, frames):
        """(B, T, frame_dim) -> (B, T, d); key j's value V_j is rows [j + m, j + m + n)."""
        return self._value_embed(frames)

    def query(self, motion_window):
        """(B, W, frame_dim) -> (B, d) from the last key_window frames."""
        recent = conditioning.history_input(self.config, motion_window[:, -self.config.key_window:])
        return self.query_cnn(recent)[:, 0]

    def token_rows(self, history_embedding):
        """E_hist (B, n, d) -> the history rows the generator's MAG gets: E_hist itself (rows of
        the n padded tokens), or with history_rows="all" (B, L, d), the w real tokens' rows being
        the value of a zero frame (the release's values start with w zero frames)."""
        c = self.config
        if c.release.history_rows == "padded":
            rows = history_embedding
        else:
            zero_frame = self._value_embed(jnp.zeros((1, 1, c.frame_dim), history_embedding.dtype))
            real_rows = jnp.broadcast_to(zero_frame, (history_embedding.shape[0], c.window, c.model_dim))
            rows = jnp.concatenate([real_rows.astype(history_embedding.dtype), history_embedding], axis=1)
        self.sow("intermediates", "rows", rows)
        return rows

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
        # Kept for inspection with apply(..., mutable=["intermediates"]); no effect otherwise.
        self.sow("intermediates", "scores", scores)
        self.sow("intermediates", "weights", weights)
        # weights_at[:, i, t] = a_{t - m - i}: weight of frame t as row i of some key's value.
        # Keys whose value would run past the buffer are masked, so cropping drops only zeros.
        padded = jnp.pad(weights, ((0, 0), (c.key_window + c.predict, 0)))
        weights_at = jnp.stack([padded[:, c.predict - i: c.predict - i + num_frames]
                                for i in range(c.predict)], axis=1)
        return jnp.einsum("bnt,btd->bnd", weights_at.astype(frame_values.dtype), frame_values)
