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


def _turned_about_vertical(frames, angle):
    """Frames turned by `angle` about the world's vertical axis through the origin, by hand."""
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float32)
    out = np.array(frames, np.float32, copy=True)
    out[..., 0:3] = frames[..., 0:3] @ turn.T
    out[..., 3:12] = (turn @ frames[..., 3:12].reshape(frames.shape[:-1] + (3, 3))).reshape(frames.shape[:-1] + (9,))
    return out


def _random_rotations(rng, shape):
    q = rng.normal(size=shape + (4,))
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
                     2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
                     2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).astype(np.float32)


def _rigid_inputs(config, seed=5):
    """random_inputs whose 24 rotation blocks are rotations (the heading tests' frames)."""
    rng = np.random.default_rng(seed)
    inputs = random_inputs(rng, config)
    for name in ("motion_window", "motion_exemplar", "history"):
        inputs[name][..., 3:219] = _random_rotations(rng, inputs[name].shape[:-1] + (24,)).reshape(
            inputs[name].shape[:-1] + (216,))
    return inputs


@pytest.mark.parametrize("absolute_outputs", ["none", "root", "pose"])
def test_heading_frame_model_turns_its_prediction_with_its_inputs(absolute_outputs):
    """Every input turned by the same angle about the vertical (and moved on the floor): the
    prediction turns and moves with it, the music style is unchanged; without the heading frame
    the turn changes the prediction."""
    config = small_config(root_xz_relative=True, velocity_input=True, heading_frame=True,
                          absolute_outputs=absolute_outputs, **STATS)
    model = RobustDancer(config)
    inputs = _rigid_inputs(config)
    params = random_params(model, inputs, seed=7)
    turned = dict(inputs)
    for name in ("motion_window", "motion_exemplar", "history"):
        turned[name] = _turned_about_vertical(inputs[name], 2.1)
        turned[name][..., [0, 2]] += np.float32([1.5, -4.0])
    base, moved = call(model, params, inputs), call(model, params, turned)
    expected = _turned_about_vertical(np.asarray(base["prediction"]), 2.1)
    expected[..., [0, 2]] += np.float32([1.5, -4.0])
    np.testing.assert_allclose(moved["prediction"], expected, atol=2e-4)
    np.testing.assert_allclose(moved["music_style"], base["music_style"], atol=1e-5)
    plain = RobustDancer(config.replace(heading_frame=False, absolute_outputs="none"))
    expected_plain = _turned_about_vertical(np.asarray(call(plain, params, inputs)["prediction"]), 2.1)
    expected_plain[..., [0, 2]] += np.float32([1.5, -4.0])
    assert np.abs(call(plain, params, turned)["prediction"] - expected_plain).max() > 1e-2


@pytest.mark.parametrize("absolute_outputs", ["none", "root", "pose"])
def test_absolute_outputs_state_the_mean_pose_from_a_zero_head(absolute_outputs):
    """A zero head (a fresh model's) predicts, at the last frame's place and heading: with
    "none" the last frame itself; with "root" the mean height and contacts, an upright root
    and the last frame's joint rotations; with "pose" the mean joint rotations too."""
    config = small_config(root_xz_relative=True, heading_frame=True, absolute_outputs=absolute_outputs, **STATS)
    model = RobustDancer(config)
    inputs = _rigid_inputs(config)
    params = random_params(model, inputs, seed=7)
    head = params["params"]["generator"]["head"]
    params["params"]["generator"]["head"] = jax.tree.map(np.zeros_like, head)
    predicted = np.asarray(call(model, params, inputs)["prediction"])
    last = inputs["motion_window"][:, -1:]
    chex.assert_shape(predicted, (2, 7, 221))
    np.testing.assert_allclose(predicted[..., [0, 2]], np.broadcast_to(last[..., [0, 2]], (2, 7, 2)), atol=1e-5)
    if absolute_outputs == "none":
        np.testing.assert_allclose(predicted, np.broadcast_to(last, predicted.shape), atol=1e-5)
        return
    cos, sin = (np.asarray(v) for v in conditioning.heading(last[:, 0]))
    facing = np.zeros((2, 1, 221), np.float32)
    facing[..., 3:12] = np.eye(3, dtype=np.float32).reshape(9)  # an upright root, turned to the last heading
    for b in range(2):
        facing[b] = _turned_about_vertical(facing[b], np.arctan2(sin[b], cos[b]))
    np.testing.assert_allclose(predicted[..., 3:12], np.broadcast_to(facing[..., 3:12], (2, 7, 9)), atol=1e-5)
    np.testing.assert_allclose(predicted[..., 1], np.full((2, 7), MOTION_MEAN[1]), atol=1e-5)
    np.testing.assert_allclose(predicted[..., 219:], np.broadcast_to(MOTION_MEAN[219:], (2, 7, 2)), atol=1e-5)
    joints = MOTION_MEAN[12:219] if absolute_outputs == "pose" else last[..., 12:219]
    np.testing.assert_allclose(predicted[..., 12:219], np.broadcast_to(joints, (2, 7, 207)), atol=1e-5)


def test_heading_is_the_nearest_turn_about_the_vertical_and_safe_upside_down():
    rng = np.random.default_rng(1)
    frames = np.zeros((5, 221), np.float32)
    frames[:, 3:12] = _random_rotations(rng, (5,))
    angles = np.float32([0.3, -2.0, 3.0, 1.0, -0.5])
    turned = np.stack([_turned_about_vertical(frames[i], angles[i]) for i in range(5)])
    (c0, s0), (c1, s1) = conditioning.heading(frames), conditioning.heading(turned)
    np.testing.assert_allclose(np.angle((np.asarray(c1) + 1j * np.asarray(s1)) / (np.asarray(c0) + 1j * np.asarray(s0))),
                               angles, atol=1e-5)
    # in the heading frame of each frame, its root faces +z: heading 0
    c, s = conditioning.heading(conditioning.turn(turned, c1, -s1))
    np.testing.assert_allclose(np.asarray(c), 1.0, atol=1e-5)
    upside_down = np.zeros((1, 221), np.float32)
    upside_down[:, 3:12] = np.diag([-1.0, -1.0, 1.0]).reshape(9)  # half a turn about z
    grad = jax.grad(lambda f: conditioning.turn(f, *conditioning.heading(f)).sum())(upside_down)
    assert np.isfinite(np.asarray(grad)).all()
    assert [float(v[0]) for v in conditioning.heading(upside_down)] == [1.0, 0.0]


def test_heading_options_are_checked():
    with pytest.raises(ValueError, match="heading_frame .* needs root_xz_relative"):
        small_config(heading_frame=True)
    with pytest.raises(ValueError, match="absolute_outputs='pose' .* needs heading_frame"):
        small_config(root_xz_relative=True, absolute_outputs="pose")
    with pytest.raises(ValueError, match="absolute_outputs must be one of"):
        small_config(root_xz_relative=True, heading_frame=True, absolute_outputs="all")
    config = small_config(root_xz_relative=True, heading_frame=True, absolute_outputs="root")
    assert ModelConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


@pytest.mark.parametrize("torso_pull", [0.0, 0.6])
def test_mean_pull_moves_the_last_frame_that_share_of_the_way_to_the_mean(torso_pull):
    """With mean_pull p a zero head predicts last + p (mean - last) in the heading frame for
    the "pose" channels (the root rotation's mean: upright), and the last frame's root x, z
    and heading; p = 1 is absolute_outputs' stated mean pose. With torso_pull q the root's and
    the spine joints' (3, 6, 9) rotations move q of the way instead."""
    config = small_config(root_xz_relative=True, heading_frame=True, absolute_outputs="pose", mean_pull=0.25,
                          torso_pull=torso_pull, **STATS)
    model = RobustDancer(config)
    inputs = _rigid_inputs(config)
    params = random_params(model, inputs, seed=7)
    params["params"]["generator"]["head"] = jax.tree.map(np.zeros_like, params["params"]["generator"]["head"])
    predicted = np.asarray(call(model, params, inputs)["prediction"])
    last = inputs["motion_window"][:, -1]
    cos, sin = (np.asarray(v) for v in conditioning.heading(last))
    canonical = np.stack([_turned_about_vertical(last[b], -np.arctan2(sin[b], cos[b])) for b in range(2)])
    mean = MOTION_MEAN.copy()
    mean[3:12] = np.eye(3).reshape(9)
    pull = np.full(221, 0.25)
    if torso_pull:
        for joint in (0, 3, 6, 9):
            pull[3 + 9 * joint:12 + 9 * joint] = torso_pull
    expected = canonical + pull * (mean - canonical)
    expected[:, [0, 2]] = canonical[:, [0, 2]]
    expected = np.stack([_turned_about_vertical(expected[b], np.arctan2(sin[b], cos[b])) for b in range(2)])
    expected[:, [0, 2]] = last[:, [0, 2]]
    np.testing.assert_allclose(predicted, np.broadcast_to(expected[:, None], predicted.shape), atol=1e-4)
    with pytest.raises(ValueError, match="mean_pull=0.5 pulls the absolute_outputs channels"):
        small_config(root_xz_relative=True, heading_frame=True, mean_pull=0.5)
    with pytest.raises(ValueError, match="mean_pull"):
        small_config(root_xz_relative=True, heading_frame=True, absolute_outputs="pose", mean_pull=0.0)
    with pytest.raises(ValueError, match="torso_pull=0.5 pulls the absolute_outputs channels"):
        small_config(root_xz_relative=True, heading_frame=True, torso_pull=0.5)
    with pytest.raises(ValueError, match="torso_pull"):
        small_config(root_xz_relative=True, heading_frame=True, absolute_outputs="pose", torso_pull=1.5)
