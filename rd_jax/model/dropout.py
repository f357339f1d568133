"""Dropout whose mask costs a few integer operations per element.

`flax.linen.Dropout` draws each element's mask bit with JAX's threefry generator: about 20 ns
an element on a CPU, 60 µs for a (1, 47, 64) activation. A dropout-sampled rollout of the
bundled model draws 14 such masks a step, which made dropout sampling half of a song's
rollout time (issue 28). Here one threefry draw per call gives a 64-bit seed, and each
element's 32 bits are MurmurHash3's finaliser (a bijection of 32-bit words with full
avalanche) applied twice to its index mixed with the seed: 1.7 µs for the same mask.
Masks of different calls, steps and rngs are independent through the threefry seed; within
a call the hash spreads consecutive indices over the whole 32-bit range.

`keep` is compared with the bits as a 32-bit threshold, so the keep rate is exact to 2⁻³².
The interface is flax's: `Dropout(rate)(x, deterministic=...)`, the rng from the "dropout"
collection, inputs scaled by 1 / keep where kept.
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

_GOLDEN = 0x9E3779B9  # 2³² / φ: consecutive indices land far apart before hashing


def _finalize(h):
    """MurmurHash3's 32-bit finaliser (uint32 -> uint32, a bijection)."""
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def hashed_bits(key, shape) -> jax.Array:
    """uint32 bits of `shape` from `key`: one threefry draw of two words, then a hash per element."""
    seed = jax.random.bits(key, (2,), jnp.uint32)
    index = jax.lax.iota(jnp.uint32, int(np.prod(shape, dtype=np.int64)))
    return _finalize(_finalize(index * jnp.uint32(_GOLDEN) + seed[0]) ^ seed[1]).reshape(shape)


def keep_mask(key, keep: float, shape) -> jax.Array:
    """Bool mask of `shape`, each element True with probability `keep` (to 2⁻³²)."""
    threshold = min(int(round(keep * 2.0**32)), 2**32 - 1)
    return hashed_bits(key, shape) < jnp.uint32(threshold)


class Dropout(nn.Module):
    """Zeroes each element with probability `rate` and scales the rest by 1 / (1 - rate)."""
    rate: float

    @nn.compact
    def __call__(self, x, *, deterministic: bool):
        if deterministic or self.rate == 0.0:
            return x
        if self.rate == 1.0:
            return jnp.zeros_like(x)
        keep = 1.0 - self.rate
        mask = keep_mask(self.make_rng("dropout"), keep, x.shape)
        return jnp.where(mask, x / jnp.asarray(keep, x.dtype), jnp.zeros_like(x))
