"""RobustDancer: style encoders + long-history encoder + generator (SPEC §2).

Every stage is a method, usable as `model.apply(params, ..., method=RobustDancer.<name>)`, and
`__call__` composes them, so training and the rollout run the same code. `deterministic=True`
disables dropout; otherwise `apply` needs an rng named "dropout".
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from rd_jax import motion
from rd_jax.errors import plural
from rd_jax.model import conditioning
from rd_jax.model.config import ModelConfig
from rd_jax.model.encoders import motion_style_encoder, music_style_encoder, pool_style
from rd_jax.model.generator import Generator
from rd_jax.model.history import LongHistoryEncoder, history_key_mask, last_valid_frames


class RobustDancer(nn.Module):
    config: ModelConfig

    def setup(self):
        c = self.config
        # The release's src_emb: one Dense for generator tokens, motion exemplar and history values.
        shared = None
        if c.release.shared_frame_embedding:
            self.frame_embedding = nn.Dense(c.model_dim, dtype=c.compute_dtype)
            shared = self.frame_embedding
        self.music_encoder = music_style_encoder(c)
        self.motion_encoder = motion_style_encoder(c, shared)
        if c.use_long_history:
            self.history_encoder = LongHistoryEncoder(c, shared)
        self.generator = Generator(c, shared)
        if c.extensions.latent_dim:
            self.latent_embedding = nn.Dense(c.model_dim, dtype=c.compute_dtype)

    def __call__(self, motion_window, beats, music_exemplar, motion_exemplar, history=None,
                 history_mask=None, deterministic: bool = True, latent=None):
        """
        motion_window (B, W, 221), beats (B, L) int32 frames-to-next-beat, music_exemplar
        (B, W, 32), motion_exemplar (B, W, 221), history (B, H, 221) with history_mask (B, H)
        bool (both ignored without the long-history encoder)
        -> {"prediction": (B, n, 221), "music_style": (B, d)}.
        """
        context = self.context(music_exemplar, motion_exemplar, history, history_mask, deterministic)
        prediction = self.predict(motion_window, beats, context, deterministic, latent)
        return {"prediction": prediction, "music_style": context["music_style"]}

    def context(self, music_exemplar, motion_exemplar, history=None, history_mask=None,
                deterministic: bool = True) -> dict:
        """Everything a prediction needs that does not depend on the input window, computed once
        for several windows: {"style", "music_style"} (see encode_style) and, with the
        long-history encoder, the history's {"keys", "values", "key_mask"}, and its "query"
        when the config takes the query from the history (history_query="history")."""
        c = self.config
        style, music_style = self.encode_style(music_exemplar, motion_exemplar, deterministic)
        keys = values = query = None
        if c.use_long_history:
            if history is None or history_mask is None:
                raise ValueError("this model uses the long-history encoder: pass history and history_mask")
            if history.shape[1] < c.key_window + c.predict:
                raise ValueError(f"history has {plural(history.shape[1], 'frame')}; at least "
                                 f"{c.key_window + c.predict} are needed for one key")
            keys, values = self.history_keys(history), self.history_frame_values(history)
            if c.release.history_query == "history":
                query = self.history_query(last_valid_frames(history, history_mask, c.key_window))
        return {**self.assemble_context(style, keys, values, history_mask, query), "music_style": music_style}

    def assemble_context(self, style, keys=None, frame_values=None, frame_mask=None, query=None) -> dict:
        """A context for `predict` from its parts: H_style (see encode_style) and, with the
        long-history encoder, history keys (B, K, d) and per-frame values (B, T, d) with the
        (B or 1, T) bool mask of the frames they cover, and the history query (B, d) when it
        does not come from the input window (history_query="history"). The rollout, which keeps
        keys and values in growing buffers, builds its context here too; its history ends with
        its input window, so the window's query is the history's."""
        context = {"style": style}
        if self.config.use_long_history:
            c = self.config
            context.update(keys=keys, values=frame_values,
                           key_mask=history_key_mask(frame_mask, c.key_window, c.predict))
            if query is not None:
                context["query"] = query
        return context

    def predict(self, motion_window, beats, context: dict, deterministic: bool = True, latent=None):
        """(B, W, 221) window, (B, L) beats and a `context` (its "style" and, with the
        long-history encoder, "keys" / "values" / "key_mask", and "query" if it has one, else
        the query comes from the window's last frames) -> (B, n, 221) predicted frames.

        With config.latent_dim > 0 a latent is needed: (B, z) -> (B, n, 221), or (B, S, z) for S
        samples of each prediction -> (B, S, n, 221)."""
        if self.config.extensions.latent_dim:
            if latent is None:
                raise ValueError(f"this model samples: pass a latent (B, {self.config.extensions.latent_dim})")
            if latent.ndim == 3:
                batch, samples = latent.shape[:2]
                tile = lambda x: jnp.repeat(x, samples, axis=0) if x.shape[0] == batch else x
                flat = self.predict(tile(motion_window), tile(beats), jax.tree.map(tile, context), deterministic,
                                    latent.reshape(batch * samples, -1))
                return flat.reshape(batch, samples, *flat.shape[1:])
            context = dict(context, style=context["style"] + self.latent_embedding(latent))
        history_embedding = None
        if self.config.use_long_history:
            query = context.get("query")
            if query is None:
                query = self.history_query(motion_window)
            history_embedding = self.history_encoder.token_rows(self.attend_history(
                query, context["keys"], context["values"], context["key_mask"]))
        return self.generate(motion_window, beats, context["style"], history_embedding, deterministic)

    def encode_music_style(self, music, deterministic: bool = True):
        """(B, W, 32) -> (B, d) music style vector (the triplet loss acts on it)."""
        return self.music_style_term(music, deterministic)[1]

    def encode_motion_style(self, motion, deterministic: bool = True):
        """(B, W, 221) -> (B, d) motion style vector."""
        return pool_style(self._motion_tokens(motion, deterministic), self.config.style_pooling)

    def encode_style(self, music_exemplar, motion_exemplar, deterministic: bool = True):
        """-> (style, music_style (B, d)).

        style is H_style: the sum of the music and motion style vectors, (B, d), for fusion "cln";
        for fusion "mt" it is the sum of the two encoders' token matrices, (B, W, d), which the
        generator appends to its motion tokens.
        """
        music_term, music_style = self.music_style_term(music_exemplar, deterministic)
        return music_term + self.motion_style_term(motion_exemplar, deterministic), music_style

    def music_style_term(self, music_exemplar, deterministic: bool = True):
        """-> (the music part of H_style, music style vector (B, d)); see encode_style.

        The rollout re-encodes the music window each step but the motion exemplar only once.
        """
        tokens = self.music_encoder(conditioning.music_input(self.config, music_exemplar),
                                    deterministic=deterministic)
        music_style = pool_style(tokens, self.config.style_pooling)
        return (tokens if self.config.fusion == "mt" else music_style), music_style

    def motion_style_term(self, motion_exemplar, deterministic: bool = True):
        """-> the motion part of H_style: (B, d) for fusion "cln", (B, W, d) for "mt"."""
        tokens = self._motion_tokens(motion_exemplar, deterministic)
        return tokens if self.config.fusion == "mt" else pool_style(tokens, self.config.style_pooling)

    def _motion_tokens(self, motion, deterministic: bool):
        return self.motion_encoder(conditioning.window_input(self.config, motion), deterministic=deterministic)

    def history_keys(self, frames):
        """(B, T, 221) -> (B, T - 9, d): key j summarises frames [j, j + 10)."""
        return self.history_encoder.keys(frames)

    def history_frame_values(self, frames):
        """(B, T, 221) -> (B, T, d): the value of key j is rows [j + 10, j + 17)."""
        return self.history_encoder.frame_values(frames)

    def history_query(self, motion_window):
        """(B, W, 221) -> (B, d) from the window's last 10 frames."""
        return self.history_encoder.query(motion_window)

    def attend_history(self, query, keys, frame_values, key_mask):
        """(B, d), (B, K, d), (B, T, d), (B, K) bool -> E_hist (B, n, d)."""
        return self.history_encoder.attend(query, keys, frame_values, key_mask)

    def generate(self, motion_window, beats, style, history_embedding, deterministic: bool = True):
        """(B, W, 221), (B, L) int, style, history rows (B, n, d) or (B, L, d) or None
        -> (B, n, 221) predicted frames."""
        return self.generator(motion_window, beats, style, history_embedding, deterministic=deterministic)


def init_params(model: RobustDancer, rng: jax.Array, history_frames: int):
    """Fresh parameters (the "params" collection) from `rng`, initialised on zero inputs of
    batch 1 with `history_frames` frames of history (the shapes do not depend on it)."""
    c = model.config
    zeros = lambda *shape, dtype=np.float32: np.zeros((1,) + shape, dtype)
    inputs = dict(motion_window=zeros(c.window, c.frame_dim), beats=zeros(c.tokens, dtype=np.int32),
                  music_exemplar=zeros(c.window, c.music_dim), motion_exemplar=zeros(c.window, c.frame_dim),
                  history=zeros(history_frames, c.frame_dim), history_mask=np.ones((1, history_frames), bool))
    if c.extensions.latent_dim:
        inputs["latent"] = zeros(c.extensions.latent_dim)
    return model.init({"params": rng}, **inputs, deterministic=True)["params"]


def latent_draw(config: ModelConfig, rng, index, batch: int):
    """The (batch, latent_dim) N(0, I) latent number `index` of the stream `rng`: the k-th
    self-fed call's in training, the k-th held latent of a rollout."""
    return jax.random.normal(jax.random.fold_in(rng, index), (batch, config.extensions.latent_dim))


def feedback_frames(config: ModelConfig, predicted):
    """(..., 221) predicted frames -> the frames an autoregressive step feeds back (the rollout
    and self-fed training): every rotation projected onto the nearest one (motion.rigid_frames),
    or the raw prediction when `config.orthonormalize_feedback` is off (the release); contacts
    are kept either way."""
    return motion.rigid_frames(predicted) if config.release.orthonormalize_feedback else predicted
