"""Conditional layer norm: y = norm(x) ⊙ (γ + Δγ(H)) + (β + Δβ(H)), against numpy.

Δγ and Δβ are functions of the per-sample style vector H only, so the same scale and shift
apply at every time step; with the MLPs outputting zero (their initial state), CLN is LN.
"""
import chex
import jax
import jax.numpy as jnp
import numpy as np

from rd_jax.model.cln import ConditionalLayerNorm

BATCH, TIME, DIM, COND, HIDDEN = 3, 4, 6, 5, 7


def numpy_layer_norm(x, eps=1e-5):
    mean = x.mean(-1, keepdims=True)
    return (x - mean) / np.sqrt(((x - mean) ** 2).mean(-1, keepdims=True) + eps)


def numpy_mlp(p, h):
    return np.maximum(h @ p["hidden"]["kernel"] + p["hidden"]["bias"], 0) @ p["out"]["kernel"] + p["out"]["bias"]


def mlp_params(params, name):
    return {"hidden": params[f"{name}_hidden"], "out": params[f"{name}_out"]}


def random_params(rng, params):
    return jax.tree.map(lambda a: jnp.asarray(rng.normal(size=a.shape), jnp.float32), params)


def setup_cln():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(BATCH, TIME, DIM)).astype(np.float32) * 3 + 1
    condition = rng.normal(size=(BATCH, COND)).astype(np.float32)
    module = ConditionalLayerNorm(HIDDEN)
    params = module.init(jax.random.key(0), x, condition)["params"]
    return rng, x, condition, module, params


def test_fresh_cln_is_plain_layer_norm():
    _, x, condition, module, params = setup_cln()
    out = module.apply({"params": params}, x, condition)
    chex.assert_shape(out, (BATCH, TIME, DIM))
    chex.assert_type(out, jnp.float32)
    np.testing.assert_allclose(out, numpy_layer_norm(x), atol=1e-5)


def test_cln_equals_affine_layer_norm_when_mlps_output_zero():
    rng, x, condition, module, params = setup_cln()
    params = random_params(rng, params)
    for name in ("delta_gamma", "delta_beta"):  # only the last layer's output matters
        params[f"{name}_out"] = jax.tree.map(jnp.zeros_like, params[f"{name}_out"])
    out = module.apply({"params": params}, x, condition)
    expected = numpy_layer_norm(x) * np.asarray(params["gamma"]) + np.asarray(params["beta"])
    np.testing.assert_allclose(out, expected, atol=1e-4)


def test_cln_matches_numpy_with_per_sample_shift_broadcast_over_time():
    rng, x, condition, module, params = setup_cln()
    params = random_params(rng, params)
    out = np.asarray(module.apply({"params": params}, x, condition))
    p = jax.tree.map(np.asarray, params)
    delta_gamma = numpy_mlp(mlp_params(p, "delta_gamma"), condition)  # (B, d): one per sample
    delta_beta = numpy_mlp(mlp_params(p, "delta_beta"), condition)
    for b in range(BATCH):
        for t in range(TIME):
            expected = numpy_layer_norm(x[b, t]) * (p["gamma"] + delta_gamma[b]) + (p["beta"] + delta_beta[b])
            np.testing.assert_allclose(out[b, t], expected, rtol=1e-4, atol=1e-4)
    # The condition, not the time step, selects the modulation: equal frames in different samples
    # with different conditions differ, equal frames at different times of one sample agree.
    same_frames = np.broadcast_to(x[:1, :1], x.shape)
    out_same = np.asarray(module.apply({"params": params}, same_frames, condition))
    np.testing.assert_allclose(out_same[:, 0], out_same[:, TIME - 1], atol=1e-6)
    assert np.abs(out_same[0, 0] - out_same[1, 0]).max() > 1e-3
