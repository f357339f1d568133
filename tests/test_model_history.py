"""The long-history encoder, against explicit numpy references.

With m = 10 (key window) and n = 7 (predicted frames):
- key j summarises history frames [j, j + 10) through two VALID convolutions (kernels 6 and 5);
- its value is the per-frame embedding of the next 7 frames [j + 10, j + 17);
- key j is usable only if all 17 of those frames exist and are valid;
- E_hist = Σ_j a_j V_j with a = softmax_j(q · k_j) over usable keys (no 1/√d scaling), so a
  fixed-capacity buffer with an invalid tail gives exactly the result of the cropped history.
"""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_testing import random_inputs, small_config, small_model
from rd_jax.model import RobustDancer
from rd_jax.model.history import history_key_mask

CONFIG = small_config()
M, N, D = CONFIG.key_window, CONFIG.predict, CONFIG.model_dim


@pytest.fixture(scope="module")
def model_and_params():
    return small_model()


def method(model, params, name):
    return jax.jit(lambda *args: model.apply(params, *args, method=getattr(RobustDancer, name)))


def numpy_conv_summary(p, window):
    """(10, 221) frames -> (d,): conv k=6 -> ReLU -> conv k=5 -> ReLU, valid, no bias, one output."""
    x = window
    for layer in ("conv_0", "conv_1"):
        kernel = p[layer]["kernel"]  # (k, in, out)
        k = kernel.shape[0]
        x = np.maximum(np.stack([sum(x[t + i] @ kernel[i] for i in range(k)) for t in range(len(x) - k + 1)]), 0)
    assert x.shape[0] == 1
    return x[0]


def test_key_mask_requires_all_seventeen_frames_valid():
    rng = np.random.default_rng(1)
    frame_mask = rng.random((3, 40)) > 0.1
    frame_mask[2] = np.arange(40) < 30  # a valid prefix, as in the rollout buffer
    key_mask = np.asarray(history_key_mask(jnp.asarray(frame_mask), M, N))
    chex.assert_shape(key_mask, (3, 40 - M + 1))
    for b in range(3):
        for j in range(40 - M + 1):
            expected = j + M + N <= 40 and frame_mask[b, j:j + M + N].all()
            assert key_mask[b, j] == expected, (b, j)
    np.testing.assert_array_equal(key_mask[2], np.arange(31) <= 30 - M - N)


def test_keys_values_and_query_match_numpy(model_and_params):
    model, params = model_and_params
    rng = np.random.default_rng(2)
    frames = rng.normal(size=(2, 25, 221)).astype(np.float32)
    keys = method(model, params, "history_keys")(frames)
    values = method(model, params, "history_frame_values")(frames)
    query = method(model, params, "history_query")(frames)
    chex.assert_shape([keys, values, query], [(2, 25 - M + 1, D), (2, 25, D), (2, D)])
    chex.assert_type([keys, values, query], jnp.float32)
    p = jax.tree.map(np.asarray, params["params"]["history_encoder"])
    for b in range(2):
        for j in range(25 - M + 1):
            # Key j sees frames [j, j + 10) and nothing else.
            np.testing.assert_allclose(keys[b, j], numpy_conv_summary(p["key_cnn"], frames[b, j:j + M]),
                                       rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(query[b], numpy_conv_summary(p["query_cnn"], frames[b, -M:]), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(values, frames @ p["value_embed"]["kernel"] + p["value_embed"]["bias"], atol=1e-4)
    # The rollout adds one key per new frame by running the key CNN on the newest 10 frames.
    np.testing.assert_allclose(method(model, params, "history_keys")(frames[:, 7:7 + M])[:, 0], keys[:, 7], atol=1e-5)


def test_attention_over_history_matches_numpy(model_and_params):
    model, params = model_and_params
    rng = np.random.default_rng(3)
    frames = 30
    query = rng.normal(size=(2, D)).astype(np.float32)
    keys = rng.normal(size=(2, frames - M + 1, D)).astype(np.float32) * 0.3
    values = rng.normal(size=(2, frames, D)).astype(np.float32)
    frame_mask = np.ones((2, frames), bool)
    frame_mask[1, 20:] = False
    key_mask = np.asarray(history_key_mask(jnp.asarray(frame_mask), M, N))
    out = method(model, params, "attend_history")(query, keys, values, key_mask)
    chex.assert_shape(out, (2, N, D))
    for b in range(2):
        valid = np.flatnonzero(key_mask[b])
        scores = keys[b, valid] @ query[b]
        a = np.exp(scores - scores.max())
        a /= a.sum()
        expected = sum(a_j * values[b, j + M:j + M + N] for a_j, j in zip(a, valid))
        np.testing.assert_allclose(out[b], expected, rtol=1e-4, atol=1e-5)


def test_buffer_with_invalid_tail_equals_cropped_history(model_and_params):
    model, params = model_and_params
    rng = np.random.default_rng(4)
    cropped = random_inputs(rng, CONFIG, 2, 33)
    buffered = dict(cropped)
    buffered["history"] = np.concatenate([cropped["history"], rng.normal(size=(2, 27, 221)).astype(np.float32) * 5], 1)
    buffered["history_mask"] = np.arange(60)[None].repeat(2, 0) < 33
    apply = jax.jit(lambda inputs: model.apply(params, **inputs)["prediction"])
    np.testing.assert_allclose(apply(buffered), apply(cropped), atol=1e-5)
    # Sanity: the history does reach the prediction (otherwise the equality above proves nothing).
    other = dict(cropped, history=cropped["history"][:, ::-1].copy())
    assert np.abs(np.asarray(apply(other)) - np.asarray(apply(cropped))).max() > 1e-4


def test_release_variants_query_from_the_history_and_rows_for_every_token():
    """history_query="history" takes the query from the history's last valid frames, and
    history_rows="all" gives the w real tokens the value of a zero frame (SPEC §2b)."""
    from rd_jax.model.history import last_valid_frames

    frames = np.arange(2 * 6 * 1, dtype=np.float32).reshape(2, 6, 1)
    mask = np.array([[True] * 6, [True] * 4 + [False] * 2])
    np.testing.assert_array_equal(np.asarray(last_valid_frames(frames, mask, 3))[..., 0], [[3, 4, 5], [7, 8, 9]])
    model, params = small_model(history_query="history", history_rows="all", shared_frame_embedding=True)
    inputs = random_inputs(np.random.default_rng(4), model.config)
    history, history_mask = inputs["history"], inputs["history_mask"].copy()
    history_mask[:, 33:] = False  # an invalid tail: the query comes from frames [23, 33)
    context = jax.jit(lambda p: model.apply(p, inputs["music_exemplar"], inputs["motion_exemplar"], history,
                                            history_mask, method=RobustDancer.context))(params)
    expected = method(model, params, "history_query")(history[:, 23:33])
    np.testing.assert_allclose(context["query"], expected, rtol=1e-5, atol=1e-5)
    rows = jax.jit(lambda p, e: model.apply(p, e, method=lambda m, e: m.history_encoder.token_rows(e)))(
        params, np.zeros((2, N, D), np.float32))
    chex.assert_shape(rows, (2, 40 + N, D))
    embedding = params["params"]["frame_embedding"]  # one embedding: tokens, exemplar and values
    assert "value_embed" not in params["params"]["history_encoder"] and "embed" not in params["params"]["generator"]
    np.testing.assert_allclose(rows[:, :40], np.broadcast_to(embedding["bias"], (2, 40, D)), atol=1e-7)
    np.testing.assert_array_equal(rows[:, 40:], 0.0)
