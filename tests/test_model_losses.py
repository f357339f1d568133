"""Losses of SPEC §3 on hand-made inputs whose values can be worked out by hand."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import skeleton
from rd_jax.model.losses import (LossWeights, excursion, excursion_loss, floor_loss, lowest_joint_height,
                                 reconstruction_losses, speed_loss, total_loss, triplet_loss, velocity_loss)


def frames_with(root, rotation, contact, shape=(2, 7)):
    """(B, n, 221) frames with constant root / rotation / contact channels."""
    frames = np.zeros(shape + (221,), np.float32)
    frames[..., 0:3], frames[..., 3:219], frames[..., 219:221] = root, rotation, contact
    return frames


def test_reconstruction_losses_are_per_part_mean_squared_errors():
    target = frames_with(0.0, 0.0, 0.0)
    prediction = frames_with(2.0, 0.5, 1.0)
    prediction[0, 0, 219] = 3.0  # one contact error of 3 instead of 1: mean over 28 contact values
    losses = reconstruction_losses(jnp.asarray(prediction), jnp.asarray(target))
    assert set(losses) == {"rotation", "root", "contact"}
    chex.assert_shape(list(losses.values()), [()] * 3)
    # float32 means: a few ulps (1e-7 each) off, by how the backend orders and scales the sum
    np.testing.assert_allclose(losses["root"], 4.0, rtol=1e-6)
    np.testing.assert_allclose(losses["rotation"], 0.25, rtol=1e-6)
    np.testing.assert_allclose(losses["contact"], (27 * 1.0 + 9.0) / 28, rtol=1e-6)
    with pytest.raises(ValueError, match="221"):
        reconstruction_losses(jnp.zeros((2, 7, 219)), jnp.zeros((2, 7, 219)))


def test_triplet_loss_uses_l2_distances_and_a_hinge_at_the_margin():
    anchor = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    positive = jnp.array([[3.0, 4.0], [1.0, 0.0], [1.0, 1.0]])  # distances 5, 1, 0
    negative = jnp.array([[0.0, 6.0], [0.0, 10.0], [1.0, 3.0]])  # distances 6, 10, 2
    # Hinges: max(5 - 6 + 3, 0) = 2, max(1 - 10 + 3, 0) = 0, max(0 - 2 + 3, 0) = 1.
    np.testing.assert_allclose(triplet_loss(anchor, positive, negative), 1.0, rtol=1e-6)
    np.testing.assert_allclose(triplet_loss(anchor, positive, negative, margin=0.5), 0.0)
    # Finite gradient even where anchor == positive (distance 0).
    grad = jax.grad(lambda a: triplet_loss(a, positive, negative))(anchor)
    chex.assert_tree_all_finite(grad)
    np.testing.assert_allclose(grad[1], 0.0)  # inactive hinge: no gradient
    # -0.8 + 1.0 cancels: float32 rounding of the unit vectors (the backend's sqrt and division
    # may be a few ulps off) is amplified about fivefold
    np.testing.assert_allclose(grad[0], (-np.array([3.0, 4.0]) / 5 + np.array([0.0, 6.0]) / 6) / 3, rtol=1e-5)


def test_total_loss_weights_the_terms_as_in_the_paper():
    prediction, target = frames_with(1.0, 2.0, 3.0), frames_with(0.0, 0.0, 0.0)
    anchor, positive, negative = jnp.zeros((2, 4)), jnp.ones((2, 4)), jnp.ones((2, 4)) * 2  # 2 - 4 + 3 = 1
    loss, terms = total_loss(jnp.asarray(prediction), jnp.asarray(target), anchor, positive, negative)
    np.testing.assert_allclose([terms["root"], terms["rotation"], terms["contact"], terms["triplet"]],
                               [1.0, 4.0, 9.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(loss, 1.0 * 4.0 + 0.2 * 1.0 + 0.02 * 9.0 + 0.1 * 1.0, rtol=1e-6)
    np.testing.assert_allclose(terms["total"], loss)
    weights = LossWeights(rotation=0.0, root=1.0, contact=0.0, triplet=0.0)
    np.testing.assert_allclose(total_loss(prediction, target, anchor, positive, negative, weights)[0], 1.0)


def test_velocity_loss_compares_frame_changes_from_the_windows_last_frame():
    rng = np.random.default_rng(0)
    prediction, target = rng.normal(size=(2, 7, 221)), rng.normal(size=(2, 7, 221))
    previous = rng.normal(size=(2, 221))
    predicted = np.diff(np.concatenate([previous[:, None], prediction], axis=1), axis=1)
    actual = np.diff(np.concatenate([previous[:, None], target], axis=1), axis=1)
    expected = np.mean(np.square(predicted - actual)[..., :219])  # contacts left out
    np.testing.assert_allclose(velocity_loss(jnp.asarray(prediction), jnp.asarray(target), jnp.asarray(previous)),
                               expected, rtol=1e-5)
    # a prediction off by a constant everywhere pays only at its first frame
    shifted = target + 0.5
    np.testing.assert_allclose(velocity_loss(jnp.asarray(shifted), jnp.asarray(target), jnp.asarray(previous)),
                               0.25 / 7, rtol=1e-5)
    # from the data's own frame before the targets: the target's motion, wherever the prediction
    # starts; a prediction that moves as the data does from its own (self-fed) frame pays nothing
    data_previous = rng.normal(size=(2, 221))
    continuing = previous[:, None] + (target - data_previous[:, None])
    np.testing.assert_allclose(velocity_loss(jnp.asarray(continuing), jnp.asarray(target), jnp.asarray(previous),
                                             jnp.asarray(data_previous)), 0.0, atol=1e-10)
    assert float(velocity_loss(jnp.asarray(continuing), jnp.asarray(target), jnp.asarray(previous))) > 0.1
    assert float(speed_loss(jnp.asarray(continuing), jnp.asarray(target), jnp.asarray(previous),
                            jnp.asarray(data_previous))) == pytest.approx(0.0, abs=1e-8)
    anchor, positive, negative = jnp.zeros((2, 4)), jnp.ones((2, 4)), jnp.ones((2, 4)) * 2
    plain_loss, plain = total_loss(prediction, target, anchor, positive, negative)
    assert "velocity" not in plain  # weight 0: not computed, the paper's loss
    weights = LossWeights(velocity=10.0)
    loss, terms = total_loss(prediction, target, anchor, positive, negative, weights, previous=previous)
    np.testing.assert_allclose(terms["velocity"], expected, rtol=1e-5)
    np.testing.assert_allclose(loss, plain_loss + 10.0 * expected, rtol=1e-5)
    with pytest.raises(ValueError, match="last frame"):
        total_loss(prediction, target, anchor, positive, negative, weights)


def test_speed_loss_asks_for_the_targets_amount_of_body_motion_whatever_its_phase():
    rng = np.random.default_rng(4)
    previous = rng.normal(size=(3, 221))
    target = previous[:, None] + np.cumsum(rng.normal(size=(3, 7, 221)), axis=1)
    changes = np.diff(np.concatenate([previous[:, None], target], axis=1), axis=1)
    target_speed = np.linalg.norm(changes[..., 3:219], axis=-1).mean(axis=1)  # (3,) per sample
    loss = lambda p: float(speed_loss(jnp.asarray(p), jnp.asarray(target), jnp.asarray(previous)))
    # half the motion (the MSE's damped average) pays for the half it lacks
    damped = previous[:, None] + 0.5 * (target - previous[:, None])
    np.testing.assert_allclose(loss(damped), np.mean(np.square(0.5 * target_speed)), rtol=1e-5)
    assert loss(np.repeat(previous[:, None], 7, axis=1)) == pytest.approx(np.mean(target_speed ** 2), rel=1e-5)
    # the same changes in another order (another phase) move as much: free, though the MSE is not
    reordered = previous[:, None] + np.cumsum(changes[:, ::-1], axis=1)
    assert loss(reordered) == pytest.approx(0.0, abs=1e-8)
    assert float(reconstruction_losses(jnp.asarray(reordered), jnp.asarray(target))["rotation"]) > 1.0
    # only the 216 rotation channels count, not the root or the contacts
    elsewhere = target.copy()
    elsewhere[..., :3] += rng.normal(size=(3, 7, 3))
    elsewhere[..., 219:] += 1.0
    assert loss(elsewhere) == pytest.approx(0.0, abs=1e-8)
    anchor, positive, negative = jnp.zeros((3, 4)), jnp.ones((3, 4)), jnp.ones((3, 4)) * 2
    plain_loss, plain = total_loss(damped, target, anchor, positive, negative)
    assert "speed" not in plain  # weight 0: not computed, the paper's loss
    weighted, terms = total_loss(damped, target, anchor, positive, negative, LossWeights(speed=4.0), previous=previous)
    np.testing.assert_allclose(terms["speed"], loss(damped), rtol=1e-5)
    np.testing.assert_allclose(weighted, plain_loss + 4.0 * loss(damped), rtol=1e-5)
    with pytest.raises(ValueError, match="last frame"):
        total_loss(damped, target, anchor, positive, negative, LossWeights(speed=4.0))


def test_excursion_loss_asks_for_the_targets_distance_from_the_windows_average_pose():
    rng = np.random.default_rng(5)
    window = rng.normal(size=(3, 40, 221))
    target = rng.normal(size=(3, 7, 221))
    centre = window[..., 12:219].mean(axis=1, keepdims=True)
    target_excursion = np.linalg.norm(target[..., 12:219] - centre, axis=-1).mean(axis=1)  # (3,) by hand
    np.testing.assert_allclose(excursion(jnp.asarray(target), jnp.asarray(window)), target_excursion, rtol=1e-5)
    loss = lambda p, w=window, tw=None: float(excursion_loss(jnp.asarray(p), jnp.asarray(target), jnp.asarray(w),
                                                             None if tw is None else jnp.asarray(tw)))
    # the mean-seeking prediction, the window's average pose, pays for all the excursion it lacks
    average = np.broadcast_to(window.mean(axis=1, keepdims=True), target.shape)
    assert loss(average) == pytest.approx(np.mean(target_excursion ** 2), rel=1e-4)
    # a pose as far away in another direction strays as much: free, though the MSE is not
    mirrored = target.copy()
    mirrored[..., 12:219] = 2 * centre - target[..., 12:219]
    assert loss(mirrored) == pytest.approx(0.0, abs=1e-6)
    # the root's rotation (turned by the tilt augmentation), the root and the contacts do not count
    elsewhere = target.copy()
    elsewhere[..., :12] += rng.normal(size=(3, 7, 12))
    elsewhere[..., 219:] += 1.0
    assert loss(elsewhere) == pytest.approx(0.0, abs=1e-6)
    # each side from its own window: a self-fed window moved bodily with its prediction pays nothing
    assert loss(target + 0.3, window + 0.3, window) == pytest.approx(0.0, abs=1e-6)
    assert loss(target + 0.3, window + 0.3) > 0.1  # the target measured from the moved window
    # the gradient pushes a too-near prediction away from the window's average
    near = jnp.asarray(average + 0.1 * (target - average), jnp.float32)
    grad = jax.grad(lambda p: excursion_loss(p, jnp.asarray(target), jnp.asarray(window)))(near)
    outward = (target - average)[..., 12:219]
    assert float(jnp.sum(grad[..., 12:219] * outward)) < 0  # descending the loss moves outward
    anchor, positive, negative = jnp.zeros((3, 4)), jnp.ones((3, 4)), jnp.ones((3, 4)) * 2
    plain_loss, plain = total_loss(average, target, anchor, positive, negative)
    assert "excursion" not in plain  # weight 0: not computed, the paper's loss
    weighted, terms = total_loss(average, target, anchor, positive, negative, LossWeights(excursion=2.0),
                                 window=window)
    np.testing.assert_allclose(terms["excursion"], loss(average), rtol=1e-5)
    np.testing.assert_allclose(weighted, plain_loss + 2.0 * loss(average), rtol=1e-5)
    with pytest.raises(ValueError, match="input window"):
        total_loss(average, target, anchor, positive, negative, LossWeights(excursion=2.0))


def test_without_the_first_change_a_step_back_from_a_drifted_window_is_free():
    """first_change=False: velocity and speed score only the n − 1 changes between the
    predicted frames, so a prediction that jumps from a drifted window straight onto the data's
    continuation pays nothing for the jump (it pays with the first change scored)."""
    rng = np.random.default_rng(7)
    data_previous = rng.normal(size=(2, 221))
    target = data_previous[:, None] + np.cumsum(rng.normal(size=(2, 7, 221)) * 0.1, axis=1)
    drifted = data_previous + 0.4  # the self-fed window's last frame
    args = jnp.asarray(target), jnp.asarray(target), jnp.asarray(drifted), jnp.asarray(data_previous)
    assert float(velocity_loss(*args)) > 0.01 and float(speed_loss(*args)) > 1e-4
    assert float(velocity_loss(*args, first_change=False)) == pytest.approx(0.0, abs=1e-10)
    assert float(speed_loss(*args, first_change=False)) == pytest.approx(0.0, abs=1e-10)
    # what is left is the mean over the changes between predicted frames, by hand
    prediction = rng.normal(size=(2, 7, 221))
    expected = np.mean(np.square(np.diff(prediction, axis=1) - np.diff(target, axis=1))[..., :219])
    np.testing.assert_allclose(velocity_loss(jnp.asarray(prediction), *args[1:], first_change=False), expected,
                               rtol=1e-5)
    anchor, positive, negative = jnp.zeros((2, 4)), jnp.ones((2, 4)), jnp.ones((2, 4)) * 2
    _, terms = total_loss(jnp.asarray(prediction), jnp.asarray(target), anchor, positive, negative,
                          LossWeights(velocity=1.0), previous=jnp.asarray(drifted), first_change=False)
    np.testing.assert_allclose(terms["velocity"], expected, rtol=1e-5)


def rest_frames(root_height, shape=(2, 7)):
    """(B, n, 221) frames in the rest pose (identity rotations) with the root at `root_height`."""
    frames = np.zeros(shape + (221,), np.float32)
    frames[..., 1] = root_height
    frames[..., 3:219] = np.tile(np.eye(3, dtype=np.float32).reshape(9), 24)
    return frames


def test_floor_loss_scores_the_lowest_joints_height_against_the_targets():
    # identity rotations: the rest skeleton, translated by the root
    lowest_rest = float(skeleton.rest_joint_positions()[:, 1].min())
    target = rest_frames(0.9)
    np.testing.assert_allclose(lowest_joint_height(jnp.asarray(target)), 0.9 + lowest_rest, atol=1e-6)
    # the whole body lifted 0.3 m: the lowest joint with it
    lifted = rest_frames(1.2)
    assert float(floor_loss(jnp.asarray(lifted), jnp.asarray(target))) == pytest.approx(0.09, rel=1e-4)
    # a pose change that keeps the lowest joint where it was costs nothing: moving the root
    # horizontally, or raising one arm (the shoulders' rotations)
    moved = target.copy()
    moved[..., 0] += 0.5
    arm = target.copy()
    arm[..., 3 + 9 * 16:3 + 9 * 17] = np.array([0, -1, 0, 1, 0, 0, 0, 0, 1], np.float32)  # left shoulder 90 deg
    for same_floor in (moved, arm):
        assert float(floor_loss(jnp.asarray(same_floor), jnp.asarray(target))) == pytest.approx(0.0, abs=1e-10)
    # a knee bent (the shin turned backwards) raises the lowest joint though the root stays put
    bent = target.copy()
    bent[..., 3 + 9 * 4:3 + 9 * 5] = np.array([1, 0, 0, 0, 0, -1, 0, 1, 0], np.float32)  # left knee 90 deg
    bent[..., 3 + 9 * 5:3 + 9 * 6] = bent[..., 3 + 9 * 4:3 + 9 * 5]  # and the right
    assert float(floor_loss(jnp.asarray(bent), jnp.asarray(target))) > 1e-3
    # in total_loss with its weight only
    style = jnp.zeros((2, 4))
    plain, terms = total_loss(jnp.asarray(lifted), jnp.asarray(target), style, style, style)
    weighted, weighted_terms = total_loss(jnp.asarray(lifted), jnp.asarray(target), style, style, style,
                                          LossWeights(floor=10.0))
    assert "floor" not in terms
    np.testing.assert_allclose(weighted - plain, 10.0 * weighted_terms["floor"], rtol=1e-5)
