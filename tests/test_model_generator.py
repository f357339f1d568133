"""The full model: generator inputs (beats, padding), residual output, dropout, fusion and
long-history switches, style pooling, config presets."""
import dataclasses
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_testing import random_inputs, small_model
from rd_jax.model import ModelConfig, RobustDancer, get_config
from rd_jax.model.encoders import pool_style
from rd_jax.model.generator import pad_window


def predictor(model, deterministic=True):
    """jit of (params, inputs[, rng]) -> prediction; params are an argument so edits don't recompile."""
    if deterministic:
        return jax.jit(lambda params, inputs: model.apply(params, **inputs)["prediction"])
    return jax.jit(lambda params, inputs, rng: model.apply(params, **inputs, deterministic=False,
                                                         rngs={"dropout": rng})["prediction"])


def max_diff(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max())


def probe(model):
    """jit of (params, inputs) -> (outputs, {module name: its output}) for the MAG and music encoder."""
    watched = ("mag", "music_encoder")

    def run(params, inputs):
        outputs, state = model.apply(params, **inputs, capture_intermediates=lambda m, _: m.name in watched,
                                     mutable=["intermediates"])
        captured = state["intermediates"]
        return outputs, {"mag": captured["generator"]["mag"]["__call__"][0],
                         "music_encoder": captured["music_encoder"]["__call__"][0]}
    return jax.jit(run)


@pytest.fixture(scope="module")
def cln_model():
    model, params = small_model()
    run = probe(model)
    return model, params, lambda p, x: run(p, x)[0]["prediction"], random_inputs(np.random.default_rng(1), model.config), run


def copy_params(params):
    return jax.tree.map(np.array, params)


def test_call_returns_prediction_and_music_style(cln_model):
    model, params, _, inputs, run = cln_model
    out, captured = run(params, inputs)
    chex.assert_shape([out["prediction"], out["music_style"]], [(2, 7, 221), (2, model.config.model_dim)])
    chex.assert_type([out["prediction"], out["music_style"]], jnp.float32)
    chex.assert_tree_all_finite(out)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(params))
    # The music style vector is the time mean of the music encoder's (B, W, d) output.
    chex.assert_shape(captured["music_encoder"], (2, 40, model.config.model_dim))
    # (float32 means over 40 tokens summed in different orders by XLA and numpy)
    np.testing.assert_allclose(out["music_style"], np.asarray(captured["music_encoder"]).mean(axis=1), atol=1e-5)


def test_beat_embedding_changes_the_prediction(cln_model):
    """The release overwrote its beat embedding, so beats never reached the model: not here."""
    model, params, predict, inputs, run = cln_model
    base = predict(params, inputs)
    shifted = dict(inputs, beats=(inputs["beats"] + 3) % (model.config.beat_cap + 1))
    assert max_diff(predict(params, shifted), base) > 1e-3
    # Frames-to-next-beat are clipped to [0, beat_cap]: past the cap they all mean "no beat soon".
    cap = model.config.beat_cap
    at_cap = dict(inputs, beats=np.full_like(inputs["beats"], cap))
    beyond_cap = dict(inputs, beats=np.full_like(inputs["beats"], cap + 25))
    np.testing.assert_array_equal(predict(params, beyond_cap), predict(params, at_cap))
    np.testing.assert_array_equal(predict(params, dict(inputs, beats=inputs["beats"] * 0 - 4)),
                                  predict(params, dict(inputs, beats=inputs["beats"] * 0)))
    # The beat embedding is the only way in: with all its rows equal, beats no longer matter.
    flat = copy_params(params)
    table = flat["params"]["generator"]["beat_embedding"]["embedding"]
    table[:] = table[0]
    np.testing.assert_allclose(predict(flat, shifted), predict(flat, inputs), atol=1e-6)


def test_padding_repeats_the_last_frame_and_is_embedded(cln_model):
    window = np.arange(2 * 4 * 3, dtype=np.float32).reshape(2, 4, 3)
    padded = np.asarray(pad_window(jnp.asarray(window), 3))
    chex.assert_shape(padded, (2, 7, 3))
    np.testing.assert_array_equal(padded[:, :4], window)
    np.testing.assert_array_equal(padded[:, 4:], np.repeat(window[:, -1:], 3, axis=1))
    model, params, predict, inputs, run = cln_model
    # Row 1 of the padding embedding marks the n padded tokens; it must reach the prediction.
    edited = copy_params(params)
    edited["params"]["generator"]["padding_embedding"]["embedding"][1] += 0.5
    assert max_diff(predict(edited, inputs), predict(params, inputs)) > 1e-3


def test_prediction_is_a_residual_on_the_padded_last_frame(cln_model):
    model, params, predict, inputs, run = cln_model
    # With the head zeroed, the residual model predicts "stay at the last input frame".
    edited = copy_params(params)
    edited["params"]["generator"]["head"] = jax.tree.map(np.zeros_like, params["params"]["generator"]["head"])
    last = np.repeat(inputs["motion_window"][:, -1:], 7, axis=1)
    np.testing.assert_allclose(predict(edited, inputs), last, atol=1e-6)
    # The switch off: same parameters, the prediction loses exactly that last frame.
    plain = RobustDancer(dataclasses.replace(model.config, residual_on_last_frame=False))
    np.testing.assert_allclose(predictor(plain)(params, inputs), predict(params, inputs) - last, atol=1e-5)


def test_fresh_model_predicts_no_change():
    """The head is zero-initialised, so before training the residual model repeats the last
    input frame (and without the residual, its output is not all zero: a normal init)."""
    model, _ = small_model()
    inputs = random_inputs(np.random.default_rng(7), model.config)
    params = jax.jit(lambda key: model.init(key, **inputs))(jax.random.key(0))
    np.testing.assert_array_equal(params["params"]["generator"]["head"]["kernel"], 0.0)
    last = np.repeat(inputs["motion_window"][:, -1:], 7, axis=1)
    np.testing.assert_allclose(predictor(model)(params, inputs), last, atol=1e-6)
    plain = RobustDancer(dataclasses.replace(model.config, residual_on_last_frame=False))
    plain_params = jax.jit(lambda key: plain.init(key, **inputs))(jax.random.key(0))
    assert np.abs(plain_params["params"]["generator"]["head"]["kernel"]).max() > 0


def test_dropout_only_when_not_deterministic(cln_model):
    model, params, predict, inputs, run = cln_model
    np.testing.assert_array_equal(predict(params, inputs), predict(params, inputs))
    noisy = predictor(model, deterministic=False)
    first = noisy(params, inputs, jax.random.key(1))
    np.testing.assert_array_equal(noisy(params, inputs, jax.random.key(1)), first)
    assert max_diff(noisy(params, inputs, jax.random.key(2)), first) > 1e-4
    assert max_diff(first, predict(params, inputs)) > 1e-4
    with pytest.raises(Exception, match="dropout"):  # raised while tracing: nothing is compiled
        jax.jit(lambda p, x: model.apply(p, **x, deterministic=False))(params, inputs)


def test_real_positions_get_no_history_signal(cln_model):
    """E_hist fills only the n padded token positions; the w real tokens see no history at the MAG."""
    model, params, predict, inputs, run = cln_model
    other = dict(inputs, history=inputs["history"][::-1] * 2 + 1)
    base, changed = (np.asarray(run(params, x)[1]["mag"]) for x in (inputs, other))
    chex.assert_shape(base, (2, 47, model.config.model_dim))
    np.testing.assert_allclose(changed[:, :40], base[:, :40], atol=1e-6)
    assert np.abs(changed[:, 40:] - base[:, 40:]).max() > 1e-3


def test_style_vector_is_pooled_music_plus_motion_style(cln_model):
    model, params, _, inputs, _ = cln_model
    style, music_style, music, motion = jax.jit(lambda p, x: (
        *model.apply(p, x["music_exemplar"], x["motion_exemplar"], method=RobustDancer.encode_style),
        model.apply(p, x["music_exemplar"], method=RobustDancer.encode_music_style),
        model.apply(p, x["motion_exemplar"], method=RobustDancer.encode_motion_style)))(params, inputs)
    chex.assert_shape([style, music_style], [(2, 16), (2, 16)])
    np.testing.assert_allclose(music_style, music, atol=1e-6)
    np.testing.assert_allclose(style, music + motion, atol=1e-5)
    tokens = np.random.default_rng(0).normal(size=(2, 5, 3)).astype(np.float32)
    np.testing.assert_allclose(pool_style(tokens, "mean"), tokens.mean(axis=1), atol=1e-6)
    np.testing.assert_array_equal(pool_style(tokens, "first"), tokens[:, 0])


def test_multimodal_transformer_fusion():
    model, params = small_model(fusion="mt")
    inputs = random_inputs(np.random.default_rng(2), model.config)
    predict = predictor(model)
    base = predict(params, inputs)
    chex.assert_shape(base, (2, 7, 221))
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    assert not any("delta_gamma" in jax.tree_util.keystr(path) for path, _ in flat)  # plain LN, no CLN
    # Style reaches the generator only as tokens: music, motion exemplar and history all matter.
    for name in ("music_exemplar", "motion_exemplar", "history"):
        assert max_diff(predict(params, dict(inputs, **{name: inputs[name][::-1].copy()})), base) > 1e-4, name


def test_without_long_history_there_is_no_history_path():
    model, params = small_model(use_long_history=False)
    assert set(params["params"]) == {"generator", "motion_encoder", "music_encoder"}
    assert "mag" not in params["params"]["generator"]
    inputs = random_inputs(np.random.default_rng(3), model.config)
    predict = predictor(model)
    base = predict(params, inputs)
    # The history is ignored entirely.
    np.testing.assert_array_equal(predict(params, dict(inputs, history=inputs["history"][::-1] + 1)), base)
    with pytest.raises(ValueError, match="use_long_history"):
        jax.jit(lambda p: model.apply(p, inputs["motion_window"], inputs["beats"], jnp.zeros((2, 16)),
                                      jnp.zeros((2, 7, 16)), method=RobustDancer.generate))(params)


def test_presets_and_config_round_trip():
    paper = get_config("paper")
    assert (paper.model_dim, paper.num_heads, paper.ffn_dim, paper.generator_layers) == (640, 10, 1920, 12)
    assert (paper.motion_encoder_layers, paper.music_encoder_layers, paper.cln_hidden_dim) == (3, 3, 1920)
    assert (paper.window, paper.predict, paper.key_window, paper.beat_cap, paper.tokens) == (40, 7, 10, 40, 47)
    assert (paper.mag_after_layer, paper.mag_beta, paper.dropout, paper.fusion) == (3, 0.1, 0.1, "cln")
    tiny = get_config("tiny", fusion="mt")
    assert ModelConfig.from_dict(json.loads(json.dumps(tiny.to_dict()))) == tiny
    with pytest.raises(ValueError, match="fusion"):
        get_config("tiny", fusion="concat")
    with pytest.raises(ValueError, match="preset"):
        get_config("huge")
    with pytest.raises(ValueError, match="unknown model config fields"):
        ModelConfig.from_dict({"model_dims": 3})
    with pytest.raises(ValueError, match="cover 9 frames"):
        get_config("tiny", history_conv_kernels=(5, 5))


def test_bfloat16_compute_keeps_float32_parameters_and_outputs(cln_model):
    model, params, predict, inputs, _ = cln_model
    half = RobustDancer(dataclasses.replace(model.config, dtype="bfloat16"))
    out = jax.jit(lambda p, x: half.apply(p, **x))(params, inputs)  # the same float32 parameters
    chex.assert_type([out["prediction"], out["music_style"]], jnp.float32)
    exact = predict(params, inputs)
    # bfloat16 keeps 8 bits of mantissa: close to, but not equal to, the float32 result.
    assert 0 < max_diff(out["prediction"], exact) < 0.05 * float(np.abs(exact).max())
