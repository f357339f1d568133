"""The training objective against the model's own forward passes scored by an independent numpy
computation of the loss (SPEC §3): the loss code is never its own reference here."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import motion
from rd_jax.model import losses
from rd_jax.model.robust_dancer import RobustDancer, init_params
from rd_jax.training import config as config_lib, objective
from rd_jax.training.config import ObjectiveConfig


def random_params(model, history_frames, rng):
    """Random values in the model's parameter shapes: any parameters will do here, and this
    avoids compiling the initialisers."""
    shapes = jax.eval_shape(lambda key: init_params(model, key, history_frames), jax.random.key(0))
    return jax.tree.map(lambda s: (0.2 * rng.normal(size=s.shape)).astype(s.dtype), shapes)


def one_layer_model_and_batch(rng, batch_size, self_fed_steps=0, history_frames=24):
    """(model, random params, random batch of W + K + n frames) for the tiny preset cut to one
    generator layer: compilation stays short, and the objective does not depend on depth."""
    config = config_lib.apply_overrides(config_lib.get_preset("tiny"),
                                        ["model.mag_after_layer=1", "model.generator_layers=1"])
    model = RobustDancer(config.model)
    params = random_params(model, history_frames, rng)
    batch = objective.example_batch(config.model, history_frames, batch_size=batch_size)
    for name, value in batch.items():
        if value.dtype == np.float32:
            batch[name] = rng.normal(size=value.shape).astype(np.float32)
    frames = config.model.tokens + self_fed_steps
    batch["motion"] = rng.normal(size=(batch_size, frames, 221)).astype(np.float32)
    batch["beats"] = rng.integers(0, 41, size=(batch_size, frames)).astype(np.int32)
    return model, params, batch


def numpy_loss(prediction, target, anchor=None, positive=None, negative=None, weights=losses.LossWeights(),
               previous=None, target_previous=None, window=None, target_window=None):
    """(total, terms) of SPEC §3's loss in float64 numpy: MSE over the rotation (3:219), root
    (0:3) and contact (219:221) channels; triplet mean_b max(|a - p + eps| - |a - n + eps| +
    margin, 0); velocity: MSE of the 219 pose channels' frame-to-frame changes (the first from
    `previous` for the prediction, from `target_previous` for the target); speed: mean_b of the
    squared difference of the mean norm of the rotation channels' frame changes; excursion:
    mean_b of the squared difference of the mean norm of the joint rotations (12:219) minus
    their mean over `window` (the target's over `target_window`)."""
    prediction, target = np.asarray(prediction, np.float64), np.asarray(target, np.float64)
    error = (prediction - target) ** 2
    terms = {"rotation": error[..., 3:219].mean(), "root": error[..., 0:3].mean(), "contact": error[..., 219:].mean()}
    total = weights.rotation * terms["rotation"] + weights.root * terms["root"] + weights.contact * terms["contact"]
    if weights.velocity or weights.speed:
        previous = np.asarray(previous, np.float64)
        target_previous = previous if target_previous is None else np.asarray(target_previous, np.float64)
        changes = lambda frames, before: np.diff(np.concatenate([before[:, None], frames], axis=1), axis=1)
        predicted_changes, target_changes = changes(prediction, previous), changes(target, target_previous)
        if weights.velocity:
            terms["velocity"] = ((predicted_changes - target_changes)[..., :219] ** 2).mean()
            total += weights.velocity * terms["velocity"]
        if weights.speed:
            speed = lambda c: np.linalg.norm(c[..., 3:219], axis=-1).mean(axis=1)
            terms["speed"] = ((speed(predicted_changes) - speed(target_changes)) ** 2).mean()
            total += weights.speed * terms["speed"]
    if weights.excursion:
        window = np.asarray(window, np.float64)
        target_window = window if target_window is None else np.asarray(target_window, np.float64)
        away = lambda frames, before: np.linalg.norm(
            frames[..., 12:219] - before[..., 12:219].mean(axis=1, keepdims=True), axis=-1).mean(axis=1)
        terms["excursion"] = ((away(prediction, window) - away(target, target_window)) ** 2).mean()
        total += weights.excursion * terms["excursion"]
    if anchor is not None:
        a, p, n = (np.asarray(x, np.float64) for x in (anchor, positive, negative))
        eps = weights.triplet_eps
        terms["triplet"] = np.maximum(np.linalg.norm(a - p + eps, axis=-1) - np.linalg.norm(a - n + eps, axis=-1)
                                      + weights.margin, 0).mean()
        total += weights.triplet * terms["triplet"]
    return total, terms


def self_fed_window_and_prediction(model, params, batch, steps):
    """The loss's self-fed window of `steps` frames (B, 40, 221) and the model's prediction
    from it (B, 7, 221), made the way a test spells out (traceable, for use inside jit)."""
    window = objective.self_fed_window(model, {"params": params}, batch, steps)
    prediction = model.apply({"params": params}, window, batch["beats"][:, steps:steps + 47],
                             batch["music_exemplar"], batch["motion_exemplar"], batch["history"],
                             batch["history_mask"])["prediction"]
    return window, prediction


def test_loss_is_teacher_forced_reconstruction_plus_triplet_on_music_style():
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(0), batch_size=3)
    batch["history_mask"][0, 20:] = False
    chex.assert_shape(batch["motion"], (3, 47, 221))
    loss_fn = objective.make_loss_fn(model)

    def forward():
        variables = {"params": params}
        out = model.apply(variables, batch["motion"][:, :40], batch["beats"], batch["music_exemplar"],
                          batch["motion_exemplar"], batch["history"], batch["history_mask"], deterministic=True)
        encode = lambda music: model.apply(variables, music, True, method=RobustDancer.encode_music_style)
        return out["prediction"], out["music_style"], encode(batch["music_positive"]), encode(batch["music_negative"])

    @jax.jit
    def everything():
        return (loss_fn(params, batch, jax.random.key(1), True), forward(),
                loss_fn(params, batch, jax.random.key(1), False)[0],
                loss_fn(params, batch, jax.random.key(2), False)[0])

    (loss, terms), (prediction, anchor, positive, negative), noisy_1, noisy_2 = everything()
    expected_loss, expected_terms = numpy_loss(prediction, batch["motion"][:, 40:], anchor, positive, negative)
    assert set(terms) == {"rotation", "root", "contact", "triplet"}
    np.testing.assert_allclose(loss, expected_loss, rtol=1e-5)
    for name in terms:
        np.testing.assert_allclose(terms[name], expected_terms[name], rtol=1e-5, atol=1e-6)
    # the weights are SPEC §3's: 1, 0.2, 0.02 and 0.1 (margin 3)
    np.testing.assert_allclose(loss, expected_terms["rotation"] + 0.2 * expected_terms["root"]
                               + 0.02 * expected_terms["contact"] + 0.1 * expected_terms["triplet"], rtol=1e-5)
    assert float(terms["triplet"]) > 0 and np.isfinite(float(loss))
    # Dropout makes the training loss depend on the key.
    assert float(noisy_1) != float(noisy_2)


@pytest.mark.parametrize("term", ["velocity", "speed", "excursion"])
def test_a_motion_term_weight_adds_its_error_from_the_windows_last_frame(term):
    """loss.velocity (frame changes) and loss.speed (how much the body moves) are scored from
    the input window's last frame, loss.excursion (how far the pose strays) from the window's
    average pose; weight 0 leaves them out, as the paper."""
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(1), batch_size=2)
    plain = objective.make_loss_fn(model)
    weighted = objective.make_loss_fn(model, ObjectiveConfig(loss=losses.LossWeights(**{term: 3.0})))
    (plain_loss, plain_terms), (loss, terms), (prediction, _, _) = jax.jit(
        lambda: (plain(params, batch, jax.random.key(0), True), weighted(params, batch, jax.random.key(0), True),
                 objective.evaluate_batch(model, {"params": params}, batch)))()
    expected = numpy_loss(prediction, batch["motion"][:, 40:], weights=losses.LossWeights(**{term: 3.0}),
                          previous=batch["motion"][:, 39], window=batch["motion"][:, :40])[1][term]
    assert term not in plain_terms and float(expected) > 0
    np.testing.assert_allclose(terms[term], expected, rtol=1e-5)
    np.testing.assert_allclose(loss, plain_loss + 3.0 * expected, rtol=1e-5)


def test_self_fed_motion_terms_score_the_datas_own_frame_changes():
    """With a self-fed window the velocity and speed terms compare the prediction's changes from
    the model's last frame with the data's changes from the data's frame before the targets:
    the data's motion, not a jump from the model's frame back to the data; the excursion, the
    prediction's from the self-fed window's average pose with the data's from its own window's."""
    steps = 3
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(5), batch_size=2, self_fed_steps=steps)
    weights = losses.LossWeights(velocity=3.0, speed=2.0, excursion=1.5)
    plain = objective.make_loss_fn(model, self_fed_steps=steps)
    weighted = objective.make_loss_fn(model, loss=weights, self_fed_steps=steps)

    def run():
        return (plain(params, batch, jax.random.key(0), True), weighted(params, batch, jax.random.key(0), True),
                *self_fed_window_and_prediction(model, params, batch, steps))

    (plain_loss, _), (loss, terms), window, prediction = jax.jit(run)()
    targets, data_previous = batch["motion"][:, 40 + steps:], batch["motion"][:, 39 + steps]
    _, expected = numpy_loss(prediction, targets, weights=weights, previous=window[:, -1],
                             target_previous=data_previous, window=window,
                             target_window=batch["motion"][:, steps:40 + steps])
    for name in ("velocity", "speed", "excursion"):
        np.testing.assert_allclose(terms[name], expected[name], rtol=1e-4)
    np.testing.assert_allclose(loss, plain_loss + 3.0 * expected["velocity"] + 2.0 * expected["speed"]
                               + 1.5 * expected["excursion"], rtol=1e-5)
    from_window = numpy_loss(prediction, targets, weights=weights, previous=window[:, -1], window=window)[1]["velocity"]
    assert abs(float(from_window) - float(expected["velocity"])) > 1e-3  # the data's frame, not the window's


def test_anchored_self_fed_root_scores_the_datas_continuation_from_where_the_window_ended():
    """With anchor_self_fed_root the self-fed prediction's root x, z is scored against the
    data's targets moved by the self-fed window's last frame minus the data's frame before the
    targets, so where on the floor the data goes on from does not matter; without, it does."""
    steps = 3
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(6), batch_size=2, self_fed_steps=steps)
    moved = dict(batch, motion=batch["motion"].copy())
    moved["motion"][:, 39 + steps:, 0] += 1.5  # the data from its frame before the targets on: elsewhere
    moved["motion"][:, 39 + steps:, 2] -= 2.0
    weights = losses.LossWeights(velocity=3.0, speed=2.0)
    anchored = objective.make_loss_fn(model, ObjectiveConfig(loss=weights, self_fed_steps=steps,
                                                             anchor_self_fed_root=True))
    plain = objective.make_loss_fn(model, loss=weights, self_fed_steps=steps)

    def run():
        key = jax.random.key(0)
        return ([loss_fn(params, data, key, True) for loss_fn in (anchored, plain) for data in (batch, moved)],
                *self_fed_window_and_prediction(model, params, batch, steps))

    ((anchored_terms, anchored_moved, plain_terms, plain_moved), window, prediction) = jax.jit(run)()
    targets = np.array(batch["motion"][:, 40 + steps:])
    targets[..., [0, 2]] += (np.asarray(window)[:, -1, [0, 2]] - batch["motion"][:, 39 + steps, [0, 2]])[:, None]
    _, expected = numpy_loss(prediction, targets)
    for name in ("rotation", "root", "contact"):
        np.testing.assert_allclose(anchored_terms[1][name], expected[name], rtol=1e-5)
    chex.assert_trees_all_close(anchored_moved, anchored_terms, rtol=1e-4)
    np.testing.assert_allclose(plain_terms[1]["velocity"], anchored_terms[1]["velocity"], rtol=1e-5)
    assert abs(float(plain_moved[1]["root"]) - float(plain_terms[1]["root"])) > 0.1
    assert abs(float(plain_terms[1]["root"]) - float(anchored_terms[1]["root"])) > 1e-3
    with pytest.raises(ValueError, match="anchor_self_fed_root needs self_fed_steps"):
        config_lib.apply_overrides(config_lib.get_preset("tiny"), ["anchor_self_fed_root=true"])


def test_teacher_forced_weight_adds_the_prediction_from_the_datas_own_window():

    steps = 3
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(2), batch_size=2, self_fed_steps=steps)
    self_fed = objective.make_loss_fn(model, self_fed_steps=steps)
    both = objective.make_loss_fn(model, self_fed_steps=steps, teacher_forced_weight=2.0)
    data_batch = dict(batch, motion=batch["motion"][:, steps:], beats=batch["beats"][:, steps:])
    (self_fed_loss, self_fed_terms), (loss, terms), (prediction, _, _) = jax.jit(
        lambda: (self_fed(params, batch, jax.random.key(0), True), both(params, batch, jax.random.key(0), True),
                 objective.evaluate_batch(model, {"params": params}, data_batch)))()
    expected, _ = numpy_loss(prediction, data_batch["motion"][:, 40:])
    np.testing.assert_allclose(terms["teacher_forced"], expected, rtol=1e-5)
    np.testing.assert_allclose(loss, self_fed_loss + 2.0 * expected, rtol=1e-5)
    # the data's window, not the self-fed one: another prediction
    assert abs(float(terms["teacher_forced"]) - float(self_fed_terms["rotation"] + 0.2 * self_fed_terms["root"]
                                                       + 0.02 * self_fed_terms["contact"])) > 1e-4
    with pytest.raises(ValueError, match="needs self_fed_steps"):
        config_lib.apply_overrides(config_lib.get_preset("tiny"), ["teacher_forced_weight=1.0"])


def test_input_noise_perturbs_pose_values_only_and_is_keyed():
    window = np.zeros((4, 40, 221), np.float32)
    window[..., 219:] = 1.0
    noisy = np.asarray(objective.noisy_window(window, jax.random.key(0), 0.05))
    chex.assert_shape(noisy, window.shape)
    np.testing.assert_array_equal(noisy[..., 219:], 1.0)  # contacts stay clean
    assert abs(noisy[..., :219].std() - 0.05) < 0.002 and abs(noisy[..., :219].mean()) < 0.002
    again = np.asarray(objective.noisy_window(window, jax.random.key(0), 0.05))
    np.testing.assert_array_equal(noisy, again)
    assert not np.array_equal(noisy, np.asarray(objective.noisy_window(window, jax.random.key(1), 0.05)))
    assert objective.noisy_window(window, jax.random.key(0), 0.0) is window


def test_height_noise_moves_each_window_up_or_down_as_a_whole():
    window = np.random.default_rng(0).normal(size=(512, 40, 221)).astype(np.float32)
    shifted = np.asarray(objective.height_shifted_window(window, jax.random.key(3), 0.1))
    change = shifted - window
    np.testing.assert_array_equal(np.delete(change, 1, axis=-1), 0.0)  # only the root height moves
    per_window = change[:, :, 1]
    np.testing.assert_allclose(per_window, np.broadcast_to(per_window[:, :1], per_window.shape), atol=1e-6)
    assert abs(per_window[:, 0].std() - 0.1) < 0.01 and abs(per_window[:, 0].mean()) < 0.015
    assert objective.height_shifted_window(window, jax.random.key(3), 0.0) is window


def test_self_fed_loss_predicts_the_data_from_the_models_own_recent_frames():
    """self_fed_steps K: the window is frames K..W+K-1 with its last K frames generated by a
    plain Python loop of model calls (first predicted frame, re-orthonormalised, appended), the
    targets are the data's frames W+K..W+K+6, and no gradient flows through the generated frames."""
    steps = 3
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(4), batch_size=2, self_fed_steps=steps)
    variables = {"params": params}
    call = jax.jit(lambda p, window, beats: model.apply(
        {"params": p}, window, beats, batch["music_exemplar"], batch["motion_exemplar"], batch["history"],
        batch["history_mask"])["prediction"])

    window = batch["motion"][:, :40]
    for k in range(steps):
        predicted = call(params, window, batch["beats"][:, k:k + 47])
        window = np.concatenate([window[:, 1:], np.asarray(motion.rigid_frames(predicted[:, :1]))], axis=1)
    np.testing.assert_array_equal(window[:, :40 - steps], batch["motion"][:, steps:40])
    generated = jax.jit(lambda v: objective.self_fed_window(model, v, batch, steps))(variables)
    np.testing.assert_allclose(generated, window, rtol=1e-5, atol=1e-5)

    encode = lambda p, music: model.apply({"params": p}, music, True, method=RobustDancer.encode_music_style)

    def reference_terms(p):  # the generated window enters as a constant
        out = call(p, window, batch["beats"][:, steps:steps + 47])
        return out, encode(p, batch["music_exemplar"]), encode(p, batch["music_positive"]), encode(p, batch["music_negative"])

    def reference(p):  # SPEC §3's loss in jax.numpy for the gradient, checked against numpy_loss below
        out, a, pos, neg = reference_terms(p)
        error = jnp.square(out - batch["motion"][:, 40 + steps:])
        distance = lambda x, y: jnp.sqrt(jnp.sum(jnp.square(x - y), axis=-1))
        triplet = jnp.mean(jnp.maximum(distance(a, pos) - distance(a, neg) + 3.0, 0.0))
        return (jnp.mean(error[..., 3:219]) + 0.2 * jnp.mean(error[..., :3]) + 0.02 * jnp.mean(error[..., 219:])
                + 0.1 * triplet)

    loss_fn = objective.make_loss_fn(model, self_fed_steps=steps)
    # everything jitted: run op by op, the self-fed loop and its gradient took over a minute
    loss, grads = jax.jit(jax.value_and_grad(lambda p: loss_fn(p, batch, jax.random.key(0), True)[0]))(params)
    expected, expected_grads = jax.jit(jax.value_and_grad(reference))(params)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    prediction, anchor, positive, negative = jax.jit(reference_terms)(params)
    np.testing.assert_allclose(loss, numpy_loss(prediction, batch["motion"][:, 40 + steps:], anchor, positive,
                                                negative)[0], rtol=1e-5)
    for got, want in zip(jax.tree.leaves(grads), jax.tree.leaves(expected_grads)):
        np.testing.assert_allclose(got, want, rtol=1e-3, atol=1e-6)
    # teacher forcing on the same batch differs: the window really is the model's own
    teacher_forced = jax.jit(objective.make_loss_fn(model), static_argnums=3)(
        params, dict(batch, motion=batch["motion"][:, steps:], beats=batch["beats"][:, steps:]), jax.random.key(0), True)[0]
    assert abs(float(teacher_forced) - float(loss)) > 1e-4


def test_self_fed_stride_keeps_several_predicted_frames_per_call():
    """stride s: K / s model calls, each appending its first s predicted frames (a Python loop
    reference)."""

    from rd_jax import motion

    steps, stride = 6, 3
    model, params, batch = one_layer_model_and_batch(np.random.default_rng(6), batch_size=2, self_fed_steps=steps)
    call = jax.jit(lambda p, window, beats: model.apply(
        {"params": p}, window, beats, batch["music_exemplar"], batch["motion_exemplar"], batch["history"],
        batch["history_mask"])["prediction"])
    window = batch["motion"][:, :40]
    for k in range(steps // stride):
        predicted = call(params, window, batch["beats"][:, k * stride:k * stride + 47])
        window = np.concatenate([window[:, stride:], np.asarray(motion.rigid_frames(predicted[:, :stride]))], axis=1)
    np.testing.assert_allclose(objective.self_fed_window(model, {"params": params}, batch, steps, stride), window,
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(window[:, :40 - steps], batch["motion"][:, steps:40])  # only the new frames
    with pytest.raises(ValueError, match="divide"):
        objective.self_fed_window(model, {"params": params}, batch, steps, 4)
    with pytest.raises(ValueError, match="self_fed_stride"):
        config_lib.apply_overrides(config_lib.get_preset("tiny"), ["self_fed_steps=6", "self_fed_stride=4"])


def test_tilt_noise_turns_each_window_about_one_horizontal_axis_within_the_angle():
    from rd_jax import motion, skeleton
    rng = np.random.default_rng(5)
    rotations = np.asarray(skeleton.axis_angle_to_matrix(rng.normal(size=(64, 6, 24, 3)) * 0.4))
    window = np.asarray(motion.pack_frames(rng.normal(size=(64, 6, 3)), rotations, rng.uniform(size=(64, 6, 2))),
                        np.float32)
    tilted = np.asarray(objective.tilted_window(jnp.asarray(window), jax.random.key(2), 15.0))
    np.testing.assert_array_equal(tilted[..., :3], window[..., :3])      # root position
    np.testing.assert_array_equal(tilted[..., 12:], window[..., 12:])    # joints 1-23 and contacts
    turn = np.einsum("btij,btkj->btik", motion.unpack_frames(tilted)[1][:, :, 0], rotations[:, :, 0])
    np.testing.assert_allclose(turn, np.broadcast_to(turn[:, :1], turn.shape), atol=1e-5)  # one turn per window
    angle = np.degrees(np.arccos(np.clip((np.trace(turn[:, 0], axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert angle.max() <= 15.0 + 1e-3 and angle.max() > 12.0 and angle.min() < 3.0
    np.testing.assert_allclose(turn[:, 0] @ np.array([0.0, 1.0, 0.0]) @ np.array([0.0, 1.0, 0.0]),
                               np.cos(np.radians(angle)), atol=1e-5)  # the up axis leans by the whole angle
    assert objective.tilted_window(window, jax.random.key(2), 0.0) is window
    # joint turns: every joint 1-23 by its own rotation within the angle, the root's tilt unchanged
    both = np.asarray(objective.tilted_window(jnp.asarray(window), jax.random.key(2), 15.0, 8.0))
    np.testing.assert_array_equal(both[..., :12], tilted[..., :12])
    np.testing.assert_array_equal(both[..., 219:], window[..., 219:])
    joint_turns = np.einsum("btjik,btjlk->btjil", motion.unpack_frames(both)[1][:, :, 1:], rotations[:, :, 1:])
    np.testing.assert_allclose(joint_turns, np.broadcast_to(joint_turns[:, :1], joint_turns.shape), atol=1e-5)
    joint_angles = np.degrees(np.arccos(np.clip((np.trace(joint_turns[:, 0], axis1=-2, axis2=-1) - 1) / 2, -1, 1)))
    assert joint_angles.max() <= 8.0 + 1e-2 and joint_angles.max() > 7.0 and joint_angles.min() < 1.0
    assert len(np.unique(np.round(joint_angles[0], 3))) > 20  # each joint its own draw
    for name in ("tilt_noise_deg", "joint_turn_noise_deg"):
        with pytest.raises(ValueError, match="needs self_fed_steps"):
            config_lib.apply_overrides(config_lib.get_preset("tiny"), [f"objective.{name}=10"])
