"""Attention maths against explicit numpy references.

What these pin down:
- the position table is the standard sinusoidal formula, row 0 included;
- softmax runs over valid keys only: a masked key gets exactly zero weight, so whatever a
  masked position holds cannot change the output, and a row with no valid key gives zeros;
- self-attention is permutation equivariant (it has no notion of order without positions);
- a plain-LN Transformer block is x + LN(Dropout(F(x))) for both sub-layers.
"""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax.model.attention import MultiHeadSelfAttention, masked_softmax, sinusoidal_positions
from rd_jax.model.transformer import TransformerBlock


def numpy_softmax(x):
    e = np.exp(x - x.max())
    return e / e.sum()


def numpy_layer_norm(x, eps=1e-5):
    mean = x.mean(-1, keepdims=True)
    return (x - mean) / np.sqrt(((x - mean) ** 2).mean(-1, keepdims=True) + eps)


def numpy_self_attention(params, x, num_heads, key_mask=None):
    """One sample at a time, one head at a time: softmax(q k^T / sqrt(c)) v over valid keys."""
    qkv = x @ params["qkv"]["kernel"] + params["qkv"]["bias"]
    batch, length, dim = x.shape
    head_dim = dim // num_heads
    qkv = qkv.reshape(batch, length, 3, num_heads, head_dim)
    out = np.zeros((batch, length, num_heads, head_dim))
    for b in range(batch):
        valid = np.ones(length, bool) if key_mask is None else key_mask[b]
        for h in range(num_heads):
            q, k, v = qkv[b, :, 0, h], qkv[b, :, 1, h], qkv[b, :, 2, h]
            for i in range(length):
                weights = numpy_softmax(q[i] @ k[valid].T / np.sqrt(head_dim))
                out[b, i, h] = weights @ v[valid]
    return out.reshape(batch, length, dim) @ params["out"]["kernel"] + params["out"]["bias"]


def to_numpy(tree):
    return jax.tree.map(lambda a: np.asarray(a, np.float64), tree)


def test_sinusoidal_positions_follow_the_standard_formula():
    length, dim = 9, 6
    table = sinusoidal_positions(length, dim)
    chex.assert_shape(table, (length, dim))
    assert table.dtype == np.float32
    for p in range(length):
        for i in range(dim // 2):
            angle = p / 10000 ** (2 * i / dim)
            np.testing.assert_allclose(table[p, 2 * i], np.sin(angle), atol=1e-6)
            np.testing.assert_allclose(table[p, 2 * i + 1], np.cos(angle), atol=1e-6)
    np.testing.assert_array_equal(table[0], [0, 1, 0, 1, 0, 1])  # row 0 is not zeroed


def test_masked_softmax_gives_masked_keys_exactly_zero_weight():
    rng = np.random.default_rng(0)
    scores = rng.normal(size=(3, 5)).astype(np.float32) * 4
    mask = np.array([[1, 0, 1, 1, 0], [0, 0, 0, 0, 1], [0, 0, 0, 0, 0]], bool)
    weights = np.asarray(masked_softmax(jnp.asarray(scores), jnp.asarray(mask)))
    assert np.all(weights[~mask] == 0.0)
    np.testing.assert_allclose(weights[0, mask[0]], numpy_softmax(scores[0, mask[0]]), rtol=1e-6)
    np.testing.assert_array_equal(weights[1], [0, 0, 0, 0, 1])
    # No valid key at all: zeros, not NaN.
    np.testing.assert_array_equal(weights[2], np.zeros(5))
    # Without a mask it is the ordinary softmax.
    np.testing.assert_allclose(np.asarray(masked_softmax(jnp.asarray(scores)))[0], numpy_softmax(scores[0]),
                               rtol=1e-6)


HEADS = 2


@pytest.fixture(scope="module")
def attention():
    """(x (2, 6, 8), params, jitted attend(x, key_mask=None))."""
    x = np.random.default_rng(1).normal(size=(2, 6, 8)).astype(np.float32)
    module = MultiHeadSelfAttention(HEADS)
    params = jax.jit(module.init)(jax.random.key(0), x)["params"]
    return x, params, jax.jit(lambda x, mask=None: module.apply({"params": params}, x, mask))


def test_self_attention_equals_numpy_reference(attention):
    x, params, attend = attention
    out = attend(x)
    chex.assert_shape(out, x.shape)
    chex.assert_type(out, jnp.float32)
    np.testing.assert_allclose(out, numpy_self_attention(to_numpy(params), x, HEADS), atol=1e-5)


def test_key_mask_restricts_softmax_to_valid_keys(attention):
    x, params, attend = attention
    mask = np.array([[1, 1, 0, 1, 0, 1], [1, 0, 0, 0, 0, 1]], bool)
    out = attend(x, mask)
    np.testing.assert_allclose(out, numpy_self_attention(to_numpy(params), x, HEADS, mask), atol=1e-5)
    # A masked key has zero weight, so its content cannot reach any *other* token's output.
    changed = x.copy()
    changed[~mask] = 100.0
    out_changed = np.asarray(attend(changed, mask))
    np.testing.assert_allclose(out_changed[mask], np.asarray(out)[mask], atol=1e-5)


def test_self_attention_is_permutation_equivariant(attention):
    x, _, attend = attention
    perm = np.array([3, 0, 5, 1, 4, 2])
    out = np.asarray(attend(x))
    np.testing.assert_allclose(np.asarray(attend(x[:, perm])), out[:, perm], atol=1e-5)
    mask = np.array([[1, 1, 0, 1, 0, 1], [0, 1, 1, 1, 1, 1]], bool)
    out = np.asarray(attend(x, mask))
    np.testing.assert_allclose(np.asarray(attend(x[:, perm], mask[:, perm])), out[:, perm], atol=1e-5)


def test_plain_block_is_residual_plus_layer_norm_of_each_sublayer():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(2, 5, 8)).astype(np.float32)
    block = TransformerBlock(num_heads=2, ffn_dim=12, dropout=0.1)
    params = jax.jit(lambda key: block.init(key, x, deterministic=True))(jax.random.key(3))["params"]
    # Random LN affines so the reference must apply them.
    for norm in ("attention_norm", "ffn_norm"):
        params[norm] = {"scale": jnp.asarray(rng.normal(size=8), jnp.float32),
                        "bias": jnp.asarray(rng.normal(size=8), jnp.float32)}
    out = jax.jit(lambda p: block.apply({"params": p}, x, deterministic=True))(params)
    p = to_numpy(params)
    y = numpy_self_attention(p["attention"], x, 2)
    h = x + numpy_layer_norm(y) * p["attention_norm"]["scale"] + p["attention_norm"]["bias"]
    y = np.maximum(h @ p["ffn_in"]["kernel"] + p["ffn_in"]["bias"], 0) @ p["ffn_out"]["kernel"] + p["ffn_out"]["bias"]
    expected = h + numpy_layer_norm(y) * p["ffn_norm"]["scale"] + p["ffn_norm"]["bias"]
    chex.assert_shape(out, x.shape)
    np.testing.assert_allclose(out, expected, atol=1e-4)
