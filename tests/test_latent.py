"""A generator conditioned on a random latent (ModelConfig.latent_dim), trained best-of-N and
rolled out with one latent draw per RolloutConfig.latent_hold_frames frames."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from model_testing import random_inputs, random_params, small_config
from rd_jax import motion
from rd_jax.data import music as music_module
from rd_jax.generation import guidance, rollout as rollout_module
from rd_jax.model import RobustDancer, losses
from rd_jax.rollout_config import RolloutConfig
from rd_jax.model.robust_dancer import latent_draw
from rd_jax.training import objective

LATENT = 4


def latent_model(seed=0, **overrides):
    """(RobustDancer with a LATENT-wide latent, random params) on the small test config."""
    config = small_config(latent_dim=LATENT, **overrides)
    model = RobustDancer(config)
    inputs = random_inputs(np.random.default_rng(0), config, 1)
    return model, random_params(model, {**inputs, "latent": np.zeros((1, LATENT), np.float32)}, seed)


def random_batch(config, rng, batch_size, frames):
    """A sampler-layout batch of `frames` motion frames with random values and a valid history."""
    batch = objective.example_batch(config, 40, batch_size=batch_size)
    for name, value in batch.items():
        if value.dtype == np.float32:
            batch[name] = rng.normal(size=value.shape).astype(np.float32)
    batch["motion"] = rng.normal(size=(batch_size, frames, 221)).astype(np.float32)
    batch["beats"] = rng.integers(0, 41, size=(batch_size, frames)).astype(np.int32)
    return batch


def test_nearest_index_picks_each_examples_closest_sample_by_rotations_and_root():
    rng = np.random.default_rng(0)
    targets = rng.normal(size=(2, 7, 221)).astype(np.float32)
    predictions = rng.normal(size=(2, 3, 7, 221)).astype(np.float32)
    predictions[0, 2] = targets[0] + 0.05
    predictions[1, 0] = targets[1] + 0.05
    # nearest in the contacts only: not nearer, the distance is rotations + 0.2 root
    predictions[1, 1, :, motion.CONTACTS] = targets[1, :, motion.CONTACTS]
    np.testing.assert_array_equal(objective.nearest_index(predictions, targets), [2, 0])
    # sample 1 of example 0: the target's root exactly, rotations a little further than sample 2's
    predictions[0, 1] = targets[0] + 0.06
    predictions[0, 1, :, motion.ROOT] = targets[0, :, motion.ROOT]
    np.testing.assert_array_equal(objective.nearest_index(predictions, targets), [2, 0])
    np.testing.assert_array_equal(objective.nearest_index(predictions, targets, root_weight=2.0), [1, 0])


def test_a_latent_model_predicts_one_sample_per_latent():
    model, params = latent_model()
    rng = np.random.default_rng(1)
    inputs = random_inputs(rng, model.config, batch=2)
    latents = rng.normal(size=(2, 3, LATENT)).astype(np.float32)
    predict = jax.jit(lambda latent: model.apply(params, **inputs, latent=latent)["prediction"])
    samples = predict(latents)
    chex.assert_shape(samples, (2, 3, 7, 221))
    for s in range(3):
        np.testing.assert_allclose(samples[:, s], predict(latents[:, s]), rtol=1e-5, atol=1e-5)
    assert np.abs(samples[:, 0] - samples[:, 1]).max() > 1e-3  # the latent matters
    with pytest.raises(ValueError, match="pass a latent"):
        model.apply(params, **inputs)
    with pytest.raises(ValueError, match="latent_dim"):
        small_config(latent_dim=LATENT, fusion="mt")


def test_best_of_n_loss_and_gradient_are_those_of_the_nearest_of_n_predictions():
    model, params = latent_model(seed=2)
    batch = random_batch(model.config, np.random.default_rng(3), 3, 47)
    key = jax.random.key(7)
    # the loss draws its (B, S, z) latents from fold_in(third split of the key, 2)
    latents = jax.random.normal(jax.random.fold_in(jax.random.split(key, 3)[2], 2), (3, 5, LATENT))
    inputs = dict(motion_window=batch["motion"][:, :40], beats=batch["beats"],
                  music_exemplar=batch["music_exemplar"], motion_exemplar=batch["motion_exemplar"],
                  history=batch["history"], history_mask=batch["history_mask"])
    targets = batch["motion"][:, 40:]

    def reference(p, sample=None, root_weight=0.2):
        # all 5 predictions made with gradient, the nearest (rotation MSE + root_weight × root MSE) scored
        samples = model.apply({"params": p}, **inputs, latent=latents)["prediction"]
        error = jnp.square(samples - targets[:, None])
        distance = error[..., motion.ROTATIONS].mean((2, 3)) + root_weight * error[..., motion.ROOT].mean((2, 3))
        index = jnp.argmin(jax.lax.stop_gradient(distance), 1) if sample is None else jnp.full(3, sample)
        return losses.pose_loss(samples[jnp.arange(3), index], targets)[0]

    weights = losses.LossWeights()
    loss_fn = objective.make_loss_fn(model, latent_samples=5)

    def pose_of(terms):
        return weights.rotation * terms["rotation"] + weights.root * terms["root"] + weights.contact * terms["contact"]

    def pose(p):
        return pose_of(loss_fn(p, batch, key, True)[1])

    expected, expected_gradient = jax.jit(jax.value_and_grad(reference))(params["params"])
    value, gradient = jax.jit(jax.value_and_grad(pose))(params["params"])
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    scored = jax.jit(reference, static_argnames=("sample", "root_weight"))  # eager flax calls take long
    assert float(expected) < float(scored(params["params"], sample=0))  # the nearest, not any sample
    chex.assert_trees_all_close(gradient, expected_gradient, rtol=1e-4, atol=1e-7)
    assert max(float(np.abs(g).max()) for g in jax.tree.leaves(gradient)) > 1e-3
    # the choice's root weight reaches it: chosen by the rotations alone, other samples are scored
    rotation_chosen = objective.make_loss_fn(model, latent_samples=5, latent_root_weight=0.0)
    by_rotations = jax.jit(lambda p: pose_of(rotation_chosen(p, batch, key, True)[1]))(params["params"])
    np.testing.assert_allclose(by_rotations, scored(params["params"], root_weight=0.0), rtol=1e-5)
    assert abs(float(by_rotations) - float(value)) > 1e-3


def test_self_fed_window_draws_a_latent_per_call_from_its_key():
    model, params = latent_model(seed=4)
    batch = random_batch(model.config, np.random.default_rng(5), 2, 47 + 6)
    window = jax.jit(lambda key: objective.self_fed_window(model, {"params": params["params"]}, batch, 6, 3, key))
    first = window(jax.random.key(1))
    np.testing.assert_array_equal(window(jax.random.key(1)), first)
    assert np.abs(window(jax.random.key(2)) - first).max() > 1e-4


def test_step_latent_holds_each_draw_for_its_frames():
    key = jax.random.key(3)
    config = small_config(latent_dim=LATENT)
    draws = np.stack([guidance.step_latent(config, key, g, 7, 2) for g in range(15)])
    chex.assert_shape(draws, (15, 2, LATENT))
    for block in (range(0, 7), range(7, 14)):
        np.testing.assert_array_equal(draws[list(block)], np.broadcast_to(draws[block[0]], (7, 2, LATENT)))
    assert np.abs(draws[6] - draws[7]).min() > 0 and np.abs(draws[13] - draws[14]).min() > 0


def test_step_latent_scales_the_same_draws():
    key = jax.random.key(3)
    config = small_config(latent_dim=LATENT)
    for generated in (0, 9):
        np.testing.assert_allclose(guidance.step_latent(config, key, generated, 7, 2, 2.5),
                                   2.5 * np.asarray(guidance.step_latent(config, key, generated, 7, 2)), rtol=1e-6)


def test_rollout_of_a_latent_model_equals_step_by_step_calls_with_its_latents():
    scale = 2.0  # a latent drawn wider than N(0, I): the rollout scales the draws it feeds
    model, params = latent_model(seed=6)
    rng = np.random.default_rng(7)
    frames_total, hold = 50, 4
    seed = np.asarray(motion.rigid_frames(rng.normal(size=(1, 40, 221)).astype(np.float32)))
    music = rng.normal(size=(1, frames_total, 32)).astype(np.float32)
    beats = rng.integers(0, 41, size=(1, frames_total)).astype(np.int32)
    exemplar = rng.normal(size=(1, 40, 221)).astype(np.float32)
    settings = RolloutConfig(latent_hold_frames=hold, latent_scale=scale)
    out = rollout_module.rollout(model, params, seed, music, beats, exemplar, chunk_steps=8, settings=settings)

    call = jax.jit(lambda *args, latent: model.apply(params, *args, latent=latent)["prediction"])
    latent_key = jax.random.fold_in(jax.random.key(0), 0)  # a deterministic rollout's latent stream
    padded_beats = np.concatenate([beats, np.full((1, 7), 40, np.int32)], axis=1)
    frames = seed
    for t in range(40, frames_total):
        latent = scale * latent_draw(model.config, latent_key, (t - 40) // hold, 1)
        prediction = call(frames[:, t - 40:t], padded_beats[:, t - 40:t + 7], music[:, t - 40:t], exemplar,
                          frames, np.ones((1, t), bool), latent=latent)
        frames = np.concatenate([frames, np.asarray(motion.rigid_frames(prediction[:, :1]))], axis=1)
    np.testing.assert_allclose(out, frames, rtol=1e-4, atol=1e-4)
    other = rollout_module.rollout(model, params, seed, music, beats, exemplar, chunk_steps=8,
                                   settings=RolloutConfig(latent_hold_frames=1, latent_scale=scale))
    assert np.abs(other - out).max() > 1e-3  # the hold decides which latent each frame gets


def _frames_with_speeds(speeds):
    """(S + 1, 221) frames at rest pose whose left elbow turns by `speeds[s]` radians from frame s
    to s + 1 (about a vertical axis): only the forearm and hand move."""
    angles = np.concatenate([[0.0], np.cumsum(speeds)])
    frames = np.zeros((len(angles), 221), np.float32)
    frames[:, 1] = 0.9
    rotations = np.broadcast_to(np.eye(3, dtype=np.float32), (len(angles), 24, 3, 3)).copy()
    c, s = np.cos(angles), np.sin(angles)
    rotations[:, 18] = np.stack([np.stack([c, 0 * c, s], -1), [0, 1, 0] * np.ones((len(angles), 3)),
                                 np.stack([-s, 0 * c, c], -1)], -2)
    frames[:, 3:219] = rotations.reshape(len(angles), 216)
    return frames


def test_beat_dip_prefers_the_future_that_slows_on_the_beat():
    on_beat = np.zeros((1, 7), bool)
    on_beat[0, 3] = True
    dip_on_beat = _frames_with_speeds([0.2, 0.2, 0.2, 0.02, 0.2, 0.2, 0.2])
    dip_off_beat = _frames_with_speeds([0.2, 0.02, 0.2, 0.2, 0.2, 0.2, 0.2])
    steady = _frames_with_speeds([0.2] * 7)
    predicted = np.stack([dip_off_beat[1:], steady[1:], dip_on_beat[1:]])[None]  # (1, 3, 7, 221)
    score = np.asarray(guidance.beat_dip(predicted, dip_on_beat[0][None], on_beat))
    chex.assert_shape(score, (1, 3))
    # the beat frame's speed over the mean speed; a joint turned by a moves 2 sin(a / 2) times its radius
    fast, slow = 2 * np.sin(0.1), 2 * np.sin(0.01)
    mean = (6 * fast + slow) / 7
    np.testing.assert_allclose(score[0], [fast / mean, 1.0, slow / mean], rtol=1e-4)
    assert np.argmin(score[0]) == 2
    # no beat among the predicted frames: every candidate scores 0, so the first is kept
    np.testing.assert_array_equal(guidance.beat_dip(predicted, dip_on_beat[0][None], np.zeros_like(on_beat)),
                                  np.zeros((1, 3)))


def _joint_speeds(frames):
    """(S + 1, 221) -> (S,) mean root-relative joint speed per frame step (numpy)."""
    joints = np.asarray(motion.frames_to_joints(np.asarray(frames, np.float64)))
    relative = joints - joints[:, :1]
    return np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean(axis=-1)


def test_beat_guided_rollout_equals_choosing_among_the_candidates_step_by_step():
    scale = 1.5  # the candidates are scaled draws
    model, params = latent_model(seed=6)
    rng = np.random.default_rng(8)
    frames_total, hold, candidates = 54, 5, 3
    seed = np.asarray(motion.rigid_frames(rng.normal(size=(1, 40, 221)).astype(np.float32)))
    music = rng.normal(size=(1, frames_total, 32)).astype(np.float32)
    beat_frames = np.array([42, 47, 49, 53])
    beats = music_module.frames_to_next_beat(beat_frames, frames_total)[None]
    exemplar = rng.normal(size=(1, 40, 221)).astype(np.float32)
    settings = RolloutConfig(latent_hold_frames=hold, latent_candidates=candidates, latent_scale=scale)
    out = rollout_module.rollout(model, params, seed, music, beats, exemplar, chunk_steps=8, settings=settings)
    chex.assert_shape(out, (1, frames_total, 221))

    call = jax.jit(lambda *args, latent: model.apply(params, *args, latent=latent)["prediction"])
    latent_key = jax.random.fold_in(jax.random.key(0), 0)
    padded_beats = np.concatenate([beats, np.full((1, 7), model.config.beat_cap, np.int32)], axis=1)
    frames, chosen = seed, []
    for t in range(40, frames_total):
        args = (frames[:, t - 40:t], padded_beats[:, t - 40:t + 7], music[:, t - 40:t], exemplar, frames,
                np.ones((1, t), bool))
        if (t - 40) % hold == 0:
            draws = [scale * latent_draw(model.config, latent_key if k == 0 else
                                                        jax.random.fold_in(latent_key, k), (t - 40) // hold, 1)
                     for k in range(candidates)]
            on_beat = padded_beats[0, t:t + 7] == 0
            scores = []
            for draw in draws:
                future = np.asarray(motion.rigid_frames(call(*args, latent=draw)))[0]
                speed = _joint_speeds(np.concatenate([frames[0, t - 1:t], future]))
                scores.append(speed[on_beat].mean() / speed.mean() if on_beat.any() else 0.0)
            chosen.append(int(np.argmin(scores)))
            latent = draws[chosen[-1]]
        prediction = call(*args, latent=latent)
        frames = np.concatenate([frames, np.asarray(motion.rigid_frames(prediction[:, :1]))], axis=1)
    np.testing.assert_allclose(out, frames, rtol=1e-4, atol=1e-4)
    assert any(chosen), "the test should see a draw other than the first chosen"


def test_beat_guidance_without_beats_is_the_unguided_rollout():
    model, params = latent_model(seed=6)
    rng = np.random.default_rng(9)
    seed = np.asarray(motion.rigid_frames(rng.normal(size=(1, 40, 221)).astype(np.float32)))
    music = rng.normal(size=(1, 50, 32)).astype(np.float32)
    no_beats = np.full((1, 50), model.config.beat_cap, np.int32)
    exemplar = rng.normal(size=(1, 40, 221)).astype(np.float32)
    outs = [rollout_module.rollout(model, params, seed, music, no_beats, exemplar, chunk_steps=8,
                                   settings=RolloutConfig(latent_candidates=k)) for k in (1, 4)]
    np.testing.assert_allclose(outs[1], outs[0], rtol=1e-5, atol=1e-5)


def test_beat_guidance_needs_a_latent_and_at_least_one_candidate():
    with pytest.raises(ValueError, match="latent_candidates must be at least 1"):
        RolloutConfig(latent_candidates=0)
    config = small_config()
    model = RobustDancer(config)
    inputs = random_inputs(np.random.default_rng(0), config, 1)
    params = random_params(model, inputs, 0)
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="needs a model with a latent"):
        rollout_module.rollout(model, params, rng.normal(size=(1, 40, 221)), rng.normal(size=(1, 50, 32)),
                               np.zeros((1, 50), np.int32), rng.normal(size=(1, 40, 221)),
                               settings=RolloutConfig(latent_candidates=2))
