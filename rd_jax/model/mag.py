"""The Multimodal Adaptation Gate fusing the long-history embedding (SPEC §2).

For each token z and its history row e:
  g = ReLU(W_g [z; e] + b_g),  h = g ⊙ (W_h e) + b_h,
  α = min(‖z‖₂ / (‖h‖₂ + eps) · β, 1),  out = Dropout(LN(z + α h)).
b_g and b_h are one learned number each with `mag_bias="scalar"`, as the paper has them ("b_g, b_h
are scalar biases"), or (d,) vectors with `mag_bias="vector"` (the Dense layer's bias for b_g), as
the release's Linear layers have them. α bounds the history term to β times the token's norm.

The release's variant (`mag_variant="two_branch"`, SPEC §2b) sums a history and an acoustic
branch, each gated by its own input and the token: h = ReLU(W_hv [e; z]) ⊙ W_v e +
ReLU(W_ha [a; z]) ⊙ W_a a (every Dense with a bias), with a zero ‖h‖ taken as 1 in α.
"""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp

from rd_jax.model.config import ModelConfig
from rd_jax.model.dropout import Dropout


def _norm(x):
    """‖x‖₂ over the last axis, keepdims, with a zero (not NaN) gradient at x = 0: h is exactly
    zero at the real positions while b_h is at its zero initialisation."""
    squared = jnp.sum(jnp.square(x.astype(jnp.float32)), axis=-1, keepdims=True)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def mag_scale(z, h, beta: float, eps: float, zero_norm_as_one: bool = False):
    """α = min(‖z‖ / (‖h‖ + eps) · β, 1) per token: (..., d), (..., d) -> (..., 1).

    `zero_norm_as_one`: ‖h‖ = 0 counts as 1 (the release's guard; α h is 0 there either way).
    """
    z_norm, h_norm = _norm(z), _norm(h)
    if zero_norm_as_one:
        h_norm = jnp.where(h_norm == 0, 1.0, h_norm)
    return jnp.minimum(z_norm / (h_norm + eps) * beta, 1.0)


class MultimodalAdaptationGate(nn.Module):
    """__call__(z (B, T, d), e (B, T, d), acoustic (B, T, d) or None, deterministic) -> (B, T, d).

    Rows of e that are zero (the real input positions) get h = b_h: a constant, no history.
    `acoustic` is the two-branch variant's second input (ignored by the paper's).
    """
    config: ModelConfig

    def branch(self, z, x, name):
        """ReLU(W_gate [x; z]) ⊙ W x, the release's layout (its input before the token)."""
        dim = z.shape[-1]
        dtype = self.config.compute_dtype
        gate = nn.relu(nn.Dense(dim, dtype=dtype, name=f"{name}_gate")(jnp.concatenate([x, z], axis=-1)))
        return gate * nn.Dense(dim, dtype=dtype, name=name)(x)

    @nn.compact
    def __call__(self, z, e, acoustic=None, *, deterministic: bool):
        c = self.config
        dim = z.shape[-1]
        two_branch = c.release.mag_variant == "two_branch"
        if two_branch:
            if acoustic is None:
                raise ValueError("the two-branch MAG needs the acoustic input")
            h = self.branch(z, e, "history") + self.branch(z, acoustic, "acoustic")
        else:
            scalar = c.mag_bias == "scalar"
            bias_shape = () if scalar else (dim,)
            gate = nn.Dense(dim, use_bias=not scalar, dtype=c.compute_dtype, name="gate")(jnp.concatenate([z, e], axis=-1))
            if scalar:
                gate = gate + self.param("gate_bias", nn.initializers.zeros, bias_shape)
            history = nn.Dense(dim, use_bias=False, dtype=c.compute_dtype, name="history")(e)
            h = nn.relu(gate) * history + self.param("history_bias", nn.initializers.zeros, bias_shape)
        alpha = mag_scale(z, h, c.mag_beta, c.mag_eps, zero_norm_as_one=two_branch)
        self.sow("intermediates", "h", h)  # for inspection (mutable=["intermediates"]); no effect otherwise
        self.sow("intermediates", "alpha", alpha)
        fused = z + alpha * h
        out = nn.LayerNorm(epsilon=c.layer_norm_eps, use_fast_variance=not c.release.precise_layer_norm, name="norm")(fused)
        return Dropout(c.dropout)(out, deterministic=deterministic)
