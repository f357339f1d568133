"""Input conditioning inside the model (rd_jax.model.conditioning): standardisation with stored
training statistics, and horizontal translation invariance (`root_xz_relative`).

Each property is checked as an equivalence against the same parameters run without the
option on inputs transformed by hand, so the tests pin exactly what the networks see.
"""
import json

import chex
import jax
import numpy as np
import pytest

from model_testing import random_inputs, random_params, small_config
from rd_jax.model import ModelConfig, RobustDancer
from rd_jax.model import conditioning
from rd_jax.model.conditioning import MOTION_STD_FLOOR, MUSIC_STD_FLOOR
from rd_jax.model.generator import pad_window
from rd_jax import workdir
from rd_jax.training import config as config_lib

RNG = np.random.default_rng(11)
MOTION_MEAN = RNG.normal(size=221).astype(np.float32)
# Some stds below the floor, as for the rotation entries that barely vary in training.
MOTION_STD = np.where(np.arange(221) % 3 == 0, 0.01, RNG.uniform(0.2, 2.0, 221)).astype(np.float32)
MUSIC_MEAN = (50 * RNG.normal(size=32)).astype(np.float32)
MUSIC_STD = np.where(np.arange(32) == 5, 0.001, RNG.uniform(1.0, 60.0, 32)).astype(np.float32)
STATS = dict(motion_mean=tuple(MOTION_MEAN.tolist()), motion_std=tuple(MOTION_STD.tolist()),
             music_mean=tuple(MUSIC_MEAN.tolist()), music_std=tuple(MUSIC_STD.tolist()))


def standardized_motion(frames, mean=MOTION_MEAN):
    return (frames - mean) / np.maximum(MOTION_STD, MOTION_STD_FLOOR)


@pytest.fixture(scope="module")
def models():
    """Plain model, the same parameters with statistics, and with horizontal invariance."""
    plain = RobustDancer(small_config())
    inputs = random_inputs(np.random.default_rng(2), plain.config)
    params = random_params(plain, inputs, seed=4)
    with_stats = RobustDancer(small_config(**STATS))
    invariant = RobustDancer(small_config(root_xz_relative=True))
    return plain, with_stats, invariant, params, inputs


def call(model, params, inputs):
    return jax.jit(lambda p, x: model.apply(p, **x))(params, inputs)


def test_music_standardisation_equals_raw_model_on_standardised_features(models):
    plain, with_stats, _, params, inputs = models
    music = inputs["music_exemplar"] * 40 + MUSIC_MEAN  # raw-feature magnitudes
    standardized = (music - MUSIC_MEAN) / np.maximum(MUSIC_STD, MUSIC_STD_FLOOR)
    encode = lambda model, x: model.apply(params, x, method=RobustDancer.encode_music_style)
    np.testing.assert_allclose(encode(with_stats, music), encode(plain, standardized), rtol=1e-4, atol=1e-5)
    assert np.abs(encode(plain, music) - encode(plain, standardized)).max() > 1e-2


def test_motion_standardisation_of_encoders_and_history(models):
    plain, with_stats, _, params, inputs = models
    frames = inputs["history"]
    z = standardized_motion(frames).astype(np.float32)
    for method in (RobustDancer.encode_motion_style, RobustDancer.history_keys,
                   RobustDancer.history_frame_values, RobustDancer.history_query):
        np.testing.assert_allclose(with_stats.apply(params, frames, method=method),
                                   plain.apply(params, z, method=method), rtol=1e-4, atol=1e-5)


def test_generator_predicts_standardised_changes_of_the_last_frame(models):
    """With statistics: prediction − last frame = std · (the raw model's prediction − last frame)
    on standardised inputs (the head outputs standardised changes, added to the raw frame)."""
    plain, with_stats, _, params, inputs = models
    standardized = dict(inputs, music_exemplar=(inputs["music_exemplar"] - MUSIC_MEAN)
                        / np.maximum(MUSIC_STD, MUSIC_STD_FLOOR))
    for name in ("motion_window", "motion_exemplar", "history"):
        standardized[name] = standardized_motion(inputs[name]).astype(np.float32)
    got = call(with_stats, params, inputs)["prediction"] - inputs["motion_window"][:, -1:]
    expected = (call(plain, params, standardized)["prediction"] - standardized["motion_window"][:, -1:]) \
        * np.maximum(MOTION_STD, MOTION_STD_FLOOR)
    chex.assert_shape(got, (2, 7, 221))
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)


def test_root_xz_relative_model_is_horizontally_translation_invariant(models):
    """Shifting every input frame by (dx, 0, dz) shifts the predicted root by the same and
    changes nothing else; without the switch the same shift changes the prediction."""
    plain, _, invariant, params, inputs = models
    shift = np.zeros(221, np.float32)
    shift[[0, 2]] = [3.0, -2.5]
    moved = dict(inputs, **{name: inputs[name] + shift for name in ("motion_window", "motion_exemplar", "history")})
    base = call(invariant, params, inputs)
    shifted = call(invariant, params, moved)
    np.testing.assert_allclose(shifted["prediction"], base["prediction"] + shift, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(shifted["music_style"], base["music_style"], rtol=1e-6, atol=1e-6)
    # a vertical shift is seen (the height above the floor matters)
    lifted = dict(inputs, motion_window=inputs["motion_window"] + np.eye(221, dtype=np.float32)[1])
    assert np.abs(call(invariant, params, lifted)["prediction"][..., 3:] - base["prediction"][..., 3:]).max() > 1e-3
    plain_shifted = call(plain, params, moved)["prediction"] - shift
    assert np.abs(plain_shifted - call(plain, params, inputs)["prediction"]).max() > 1e-3


def test_root_xz_relative_sees_the_window_relative_to_its_last_frame(models):
    """The generator and motion encoder see x, z relative to the window's last frame, the
    history encoder sees none: equal to the plain model on inputs transformed that way."""
    plain, _, invariant, params, inputs = models
    window = inputs["motion_window"]
    relative = window.copy()
    relative[..., [0, 2]] -= window[:, -1:, [0, 2]]
    np.testing.assert_allclose(invariant.apply(params, window, method=RobustDancer.encode_motion_style),
                               plain.apply(params, relative, method=RobustDancer.encode_motion_style),
                               rtol=1e-5, atol=1e-5)
    dropped = inputs["history"].copy()
    dropped[..., [0, 2]] = 0
    np.testing.assert_allclose(invariant.apply(params, inputs["history"], method=RobustDancer.history_keys),
                               plain.apply(params, dropped, method=RobustDancer.history_keys), rtol=1e-5, atol=1e-5)


def test_velocity_input_appends_frame_differences_per_second():
    config = small_config(velocity_input=True, root_xz_relative=True)
    frames = np.random.default_rng(3).normal(size=(2, 6, 221)).astype(np.float32)
    conditioned = np.asarray(conditioning.window_input(config, frames))
    chex.assert_shape(conditioned, (2, 6, 442))
    np.testing.assert_array_equal(conditioned[:, 0, 221:], 0.0)
    np.testing.assert_allclose(conditioned[:, 1:, 221:], (frames[:, 1:] - frames[:, :-1]) * 20, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(conditioned[:, :, [0, 2]], frames[:, :, [0, 2]] - frames[:, -1:, [0, 2]], atol=1e-6)
    # the generator's padding repeats the last frame: its velocity is zero
    padded = np.asarray(conditioning.window_input(config, np.asarray(pad_window(frames, 3))))
    np.testing.assert_array_equal(padded[:, 6:, 221:], 0.0)
    model = RobustDancer(config)
    inputs = random_inputs(np.random.default_rng(0), config)
    shapes = jax.eval_shape(model.init, jax.random.key(0), **inputs)["params"]
    assert shapes["generator"]["embed"]["kernel"].shape == (442, config.model_dim)
    assert shapes["motion_encoder"]["embed"]["kernel"].shape == (442, config.model_dim)
    assert shapes["history_encoder"]["value_embed"]["kernel"].shape == (221, config.model_dim)


def test_statistics_validate_and_round_trip_through_json():
    config = small_config(root_xz_relative=True, **STATS)
    assert ModelConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    hash(config)  # usable as a static jit argument
    with pytest.raises(ValueError, match="motion_mean and motion_std"):
        small_config(motion_mean=(0.0,) * 221)
    with pytest.raises(ValueError, match="music_mean and music_std must both be empty or have 32"):
        small_config(music_mean=(0.0,) * 3, music_std=(1.0,) * 3)
    with pytest.raises(ValueError, match="music_std must be positive"):
        small_config(music_mean=(0.0,) * 32, music_std=(0.0,) * 32)


def test_train_config_takes_statistics_from_the_cache_only_when_asked():
    stats = {name: np.asarray(STATS[name], np.float32) for name in STATS}
    base = config_lib.apply_overrides(config_lib.get_preset("tiny"),
                                      ["data.normalize_motion=true", "data.normalize_music=true"])
    filled = config_lib.with_feature_statistics(base, stats)
    np.testing.assert_array_equal(np.asarray(filled.model.motion_std, np.float32), MOTION_STD)
    np.testing.assert_array_equal(np.asarray(filled.model.music_mean, np.float32), MUSIC_MEAN)
    raw = config_lib.apply_overrides(base, ["data.normalize_motion=false", "data.normalize_music=false"])
    cleared = config_lib.with_feature_statistics(config_lib.with_feature_statistics(raw, stats), stats)
    assert cleared.model.motion_mean == () and cleared.model.music_std == ()
    assert config_lib.TrainConfig.from_dict(json.loads(json.dumps(filled.to_dict()))) == filled
    # a resumed run on another cache is refused with a readable difference
    other = config_lib.with_feature_statistics(base, {**stats, "music_mean": stats["music_mean"] + 1})
    differences = workdir.config_differences(filled.to_dict(), other.to_dict())
    assert len(differences) == 1
    assert differences[0].startswith("model.extensions.music_mean: [") and len(differences[0]) < 170
