"""The model's dropout (rd_jax.model.dropout): flax's interface and semantics, a hashed mask
whose bits are uniform and independent across elements, calls and rngs."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax.model.dropout import Dropout, _finalize, hashed_bits, keep_mask


def apply(rate, x, rng, deterministic=False):
    return Dropout(rate).apply({}, x, deterministic=deterministic, rngs={"dropout": rng})


def test_finalizer_is_murmur3_fmix32():
    # MurmurHash3's fmix32 computed with Python integers
    def reference(h):
        h ^= h >> 16
        h = (h * 0x85EBCA6B) & 0xFFFFFFFF
        h ^= h >> 13
        h = (h * 0xC2B2AE35) & 0xFFFFFFFF
        return h ^ (h >> 16)

    words = np.array([0, 1, 2, 0x9E3779B9, 0xFFFFFFFF, 123456789], dtype=np.uint32)
    got = np.asarray(_finalize(jnp.asarray(words)))
    np.testing.assert_array_equal(got, [reference(int(w)) for w in words])
    assert reference(0) == 0 and got[1] != 1  # a bijection that moves everything but 0


@pytest.mark.parametrize("rate", [0.1, 0.5, 0.9])
def test_keeps_the_expected_fraction_and_scales_the_kept(rate):
    x = jnp.ones((4, 250, 250))
    out = np.asarray(apply(rate, x, jax.random.key(3)))
    kept = out != 0
    # 250,000 Bernoulli draws: 5 standard deviations of the kept fraction
    sigma = np.sqrt(rate * (1 - rate) / kept.size)
    assert abs(kept.mean() - (1 - rate)) < 5 * sigma
    np.testing.assert_allclose(out[kept], 1 / (1 - rate), rtol=1e-6)
    assert abs(out.mean() - 1.0) < 5 * sigma / (1 - rate)  # mean preserved


def test_deterministic_rate_zero_and_rate_one():
    x = jnp.arange(12.0).reshape(3, 4)
    np.testing.assert_array_equal(apply(0.5, x, jax.random.key(0), deterministic=True), x)
    np.testing.assert_array_equal(apply(0.0, x, jax.random.key(0)), x)
    np.testing.assert_array_equal(apply(1.0, x, jax.random.key(0)), np.zeros((3, 4)))
    with pytest.raises(Exception, match="dropout"):  # no rng given and not deterministic
        Dropout(0.5).apply({}, x, deterministic=False)


def test_same_rng_same_mask_other_rng_independent_mask():
    x = jnp.ones((64, 64))
    first, again = (np.asarray(apply(0.5, x, jax.random.key(7))) != 0 for _ in range(2))
    other = np.asarray(apply(0.5, x, jax.random.key(8))) != 0
    np.testing.assert_array_equal(first, again)
    # two independent fair masks agree on half the elements (4,096 draws: 5 sigma = 0.039)
    assert abs((first == other).mean() - 0.5) < 0.04


def test_bits_are_uniform_and_uncorrelated():
    bits = np.asarray(hashed_bits(jax.random.key(11), (1 << 18,))).astype(np.int64)
    # each of the 32 bit positions is set half the time
    per_bit = ((bits[:, None] >> np.arange(32)) & 1).mean(axis=0)
    assert np.all(np.abs(per_bit - 0.5) < 5 * 0.5 / np.sqrt(len(bits)))
    # neighbouring elements (the layout a mask is read in) are uncorrelated
    u = bits / 2.0**32
    for lag in (1, 2, 64):
        assert abs(np.corrcoef(u[:-lag], u[lag:])[0, 1]) < 5 / np.sqrt(len(u))
    # 16 equal bins of the value hold equal counts (chi-square, 15 degrees of freedom, p ~ 1e-6)
    counts = np.bincount(bits >> 28, minlength=16)
    assert ((counts - len(bits) / 16) ** 2 / (len(bits) / 16)).sum() < 50


def test_masks_of_nearby_rngs_are_not_shifted_copies():
    # folded-in step keys, as the rollout makes them: no mask equals another one shifted
    key = jax.random.key(0)
    masks = np.stack([np.asarray(keep_mask(jax.random.fold_in(key, t), 0.5, (512,))) for t in range(8)])
    for a in range(8):
        for b in range(8):
            for shift in range(-8, 9):
                if a == b and shift == 0:
                    continue
                agree = (np.roll(masks[a], shift) == masks[b]).mean()
                assert agree < 0.62, (a, b, shift)  # 512 fair draws: 0.5 +- 5 sigma (0.11)


def test_two_calls_in_one_module_draw_different_masks():
    # the Transformer block applies one Dropout instance twice: each call its own rng
    import flax.linen as nn

    class Twice(nn.Module):
        @nn.compact
        def __call__(self, x):
            drop = Dropout(0.5)
            return drop(x, deterministic=False), drop(x, deterministic=False)

    a, b = Twice().apply({}, jnp.ones((64, 64)), rngs={"dropout": jax.random.key(1)})
    assert abs((np.asarray(a != 0) == np.asarray(b != 0)).mean() - 0.5) < 0.04
