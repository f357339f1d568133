"""Robust Dancer's training objective on a sampler batch (SPEC §3), as a pure loss function."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from rd_jax import motion, skeleton
from rd_jax.data.sampler import empty_batch
from rd_jax.errors import plural
from rd_jax.model import losses
from rd_jax.model.config import ModelConfig
from rd_jax.model.robust_dancer import RobustDancer, feedback_frames, latent_draw
from rd_jax.training.config import ObjectiveConfig


def example_batch(model_config: ModelConfig, history_frames: int, batch_size: int = 1,
                  self_fed_steps: int = 0) -> dict:
    """Zeros in the sampler's batch layout (rd_jax.data.sampler.empty_batch) for this model,
    L = W + K + n frames for K `self_fed_steps`, every history frame valid."""
    batch = empty_batch(batch_size, model_config.window, model_config.tokens + self_fed_steps, history_frames)
    batch["history_mask"][:] = True
    return batch


def _model_inputs(batch: dict, window: int) -> dict:
    return dict(motion_window=batch["motion"][:, :window], beats=batch["beats"],
                music_exemplar=batch["music_exemplar"], motion_exemplar=batch["motion_exemplar"],
                history=batch["history"], history_mask=batch["history_mask"])


def noisy_window(motion_window, rng, std: float):
    """(B, W, 221) input frames with N(0, std²) added to the 219 pose values (not the contacts).

    Training on perturbed inputs against clean targets teaches the generator to steer a slightly
    wrong state back, which is what the autoregressive rollout needs once its own errors are fed
    back (exposure bias); std 0 returns the window unchanged.
    """
    if std == 0:
        return motion_window
    noise = std * jax.random.normal(rng, motion_window.shape, motion_window.dtype)
    return motion_window + noise.at[..., motion.POSE_DIM:].set(0)


def height_shifted_window(motion_window, rng, std: float):
    """(B, W, 221) input frames with each sample's root height shifted by one N(0, std²) draw
    (the whole window moves up or down together; targets are not shifted).

    The rollout's height errors are slow and of one sign, so i.i.d. per-frame noise does not
    show them; a window that is bodily too high or too low against clean targets teaches the
    generator to bring the root back to the height its legs imply. std 0: unchanged.
    """
    if std == 0:
        return motion_window
    shift = std * jax.random.normal(rng, motion_window.shape[:1], motion_window.dtype)
    return jnp.asarray(motion_window).at[..., 1].add(shift[:, None])


def tilted_window(motion_window, rng, max_deg: float, joint_max_deg: float = 0.0):
    """(B, W, 221) input frames with each sample's whole window turned about one random
    horizontal axis (world x-z plane, through the root) by an angle drawn uniformly from
    [0, max_deg] degrees (the root rotation R becomes T R in every frame), and each of its
    joints 1-23 turned by its own random rotation (axis uniform on the sphere, angle uniform in
    [0, joint_max_deg]; the local rotation R_j becomes T_j R_j in every frame); root position
    and contacts are unchanged.

    The rollout's lean is an orientation error, of the root and of the spine, that the model
    carries on (docs/long_dances.md, "Where the lean comes from"): windows so turned against
    targets that are not teach the model to come back. Both angles 0: unchanged.
    """
    if max_deg == 0 and joint_max_deg == 0:
        return motion_window
    angle_rng, axis_rng = jax.random.split(rng)
    joint_angle_rng, joint_axis_rng = jax.random.split(jax.random.fold_in(rng, 1))
    batch, frames = motion_window.shape[:2]
    angle = jnp.deg2rad(max_deg) * jax.random.uniform(angle_rng, (batch, 1))
    heading = 2 * jnp.pi * jax.random.uniform(axis_rng, (batch,))
    root_axis = jnp.stack([jnp.cos(heading), jnp.zeros_like(heading), jnp.sin(heading)], axis=-1)[:, None]
    joint_axis = jax.random.normal(joint_axis_rng, (batch, 23, 3))
    joint_axis = joint_axis / jnp.linalg.norm(joint_axis, axis=-1, keepdims=True)
    joint_angle = jnp.deg2rad(joint_max_deg) * jax.random.uniform(joint_angle_rng, (batch, 23, 1))
    turns = skeleton.axis_angle_to_matrix(jnp.concatenate([root_axis * angle[..., None], joint_axis * joint_angle],
                                                          axis=1)).astype(motion_window.dtype)  # (B, 24, 3, 3)
    rotations = motion_window[..., motion.ROTATIONS].reshape(batch, frames, 24, 3, 3)
    turned = jnp.einsum("bjik,btjkl->btjil", turns, rotations).reshape(batch, frames, 216)
    return jnp.asarray(motion_window).at[..., motion.ROTATIONS].set(turned)


def self_fed_window(model: RobustDancer, variables, batch: dict, steps: int, stride: int = 1, rng=None):
    """The input window after the model has generated `steps` frames itself, as the rollout
    would: starting from the batch's first W frames, each model call appends the first
    `stride` predicted frames (fed back as the rollout does, robust_dancer.feedback_frames)
    and drops as many of the oldest, so `steps / stride` calls generate the `steps` frames
    (stride 1 is the rollout's own step; a larger stride buys a longer self-fed horizon for the
    same cost, with frames predicted up to `stride` frames ahead). Call k reads beats [k stride, k stride + W + n);
    the exemplars and history stay the batch's; no dropout; a model with a latent draws one per
    call from `rng`, as the rollout does. -> (B, W, 221), no gradient.
    """
    window, predict = model.config.window, model.config.predict
    if not 1 <= stride <= predict or steps % stride:
        raise ValueError(f"self-fed stride must be in 1..{predict} and divide the {plural(steps, 'step')}, "
                         f"got {stride}")
    # Style and history keys/values do not change between the steps: computed once.
    context = model.apply(variables, batch["music_exemplar"], batch["motion_exemplar"], batch["history"],
                          batch["history_mask"], method=RobustDancer.context)

    if model.config.extensions.latent_dim and rng is None:
        raise ValueError("this model samples: self_fed_window needs an rng for its latents")

    def step(frames, k):
        beats = jax.lax.dynamic_slice_in_dim(batch["beats"], k * stride, window + predict, axis=1)
        latent = latent_draw(model.config, rng, k, frames.shape[0]) if model.config.extensions.latent_dim else None
        prediction = model.apply(variables, frames, beats, context, True, latent, method=RobustDancer.predict)
        return jnp.concatenate([frames[:, stride:], feedback_frames(model.config, prediction[:, :stride])], axis=1), None

    frames, _ = jax.lax.scan(step, batch["motion"][:, :window], jnp.arange(steps // stride))
    return jax.lax.stop_gradient(frames)


def anchored_targets(targets, window_last, data_previous):
    """(B, n, 221) data targets moved horizontally (root x, z) by where the (B, 221) input
    window's last frame stands against the (B, 221) data frame before the targets: the data's
    continuation from where a self-fed window ended up.

    A model with horizontal invariance (ModelConfig.root_xz_relative) cannot see how far its
    self-fed frames have wandered from the data's, so scoring its root against the data's
    unmoved targets asks for a jump back it cannot know, an error that grows with the wander."""
    targets = jnp.asarray(targets)
    offset = jnp.asarray(window_last)[:, [0, 2]] - jnp.asarray(data_previous)[:, [0, 2]]
    return targets.at[..., jnp.array([0, 2])].add(offset[:, None].astype(targets.dtype))


def nearest_index(predictions, targets, root_weight: float = 0.2):
    """(B, S, n, 221) sampled predictions, (B, n, 221) targets -> (B,) int: each example's
    sample nearest its target (rotation MSE + `root_weight` × root MSE), without gradient."""
    error = jnp.square(predictions.astype(jnp.float32) - targets[:, None].astype(jnp.float32))
    distance = (jnp.mean(error[..., motion.ROTATIONS], axis=(2, 3))
                + root_weight * jnp.mean(error[..., motion.ROOT], axis=(2, 3)))
    return jnp.argmin(jax.lax.stop_gradient(distance), axis=1)


def nearest_latent(model: RobustDancer, variables, inputs: dict, targets, latents, root_weight: float = 0.2):
    """(B, S, z) latents -> (B, z): each example's latent whose prediction from `inputs` (the
    model's keyword arguments, deterministic, without gradient) is nearest its target
    (nearest_index with `root_weight`).

    Scoring only the prediction from the nearest of S latents (best-of-N, as implicit maximum
    likelihood estimation) pulls some sample towards every future the data has, where scoring
    one prediction pulls it to their average, a dance that moves less than any of them. The
    latent is chosen first and the loss then predicts from it alone: S forward passes and one
    backward, where scoring the nearest of S predictions made with gradient costs S backward
    passes, each about twice a forward."""
    predictions = model.apply(jax.lax.stop_gradient(variables), **inputs, deterministic=True,
                              latent=latents)["prediction"]
    best = nearest_index(predictions, targets, root_weight)
    return jnp.take_along_axis(latents, best[:, None, None], axis=1)[:, 0]


def make_loss_fn(model: RobustDancer, objective: ObjectiveConfig = ObjectiveConfig(), **fields):
    """loss_fn(params, batch, rng, deterministic) -> (total loss, {"rotation", "root",
    "contact", "triplet"}): prediction of frames W+K..W+K+n-1 from the window of frames
    K..W+K-1, plus the triplet loss on the music style of the exemplar vs. the
    positive/negative windows; the batch holds L = W + K + n frames. `objective`
    (rd_jax.training.config.ObjectiveConfig) says how, with `fields` replacing its fields
    (make_loss_fn(model, self_fed_steps=4)).

    The terms are weighted by objective.loss. With K = `self_fed_steps` = 0 the window is the
    data's (teacher forcing, as the paper trains). With K > 0 its last K frames are the model's
    own (self_fed_window) while the targets stay the data's, so the model learns to steer its
    own slightly wrong frames back to the dance instead of compounding them, which is what the
    autoregressive rollout needs (scheduled sampling / auto-conditioning); `self_fed_stride`
    frames per model call (see self_fed_window). With `teacher_forced_weight` w > 0 (and K > 0)
    the loss adds w times the pose terms of the same targets predicted from the data's window
    (frames K..W+K-1), reported as "teacher_forced". With `anchor_self_fed_root` the self-fed
    prediction's targets are the data's moved to where the self-fed window ended
    (anchored_targets). A model with a latent scores, of `latent_samples` latents, the one
    nearest the target (nearest_latent, with `latent_root_weight`). When not deterministic, the
    input frames also get `input_noise` (see noisy_window) and `height_noise` (see
    height_shifted_window). The excursion term (rd_jax.model.losses.excursion_loss) measures the
    target's from the data's clean window before it, the prediction's from its input window.
    """
    objective = dataclasses.replace(objective, **fields)
    weights, input_noise, height_noise = objective.loss, objective.input_noise, objective.height_noise
    self_fed_steps, self_fed_stride = objective.self_fed_steps, objective.self_fed_stride
    teacher_forced_weight, anchor_self_fed_root = objective.teacher_forced_weight, objective.anchor_self_fed_root
    latent_samples, latent_root_weight = objective.latent_samples, objective.latent_root_weight
    free_self_fed_step, tilt_noise_deg = objective.free_self_fed_step, objective.tilt_noise_deg
    joint_turn_noise_deg = objective.joint_turn_noise_deg
    window, predict = model.config.window, model.config.predict

    def loss_fn(params, batch, rng, deterministic):
        variables = {"params": params}
        generation_rng, style_rng, noise_rng = jax.random.split(rng, 3)
        height_rng, latent_rng = jax.random.fold_in(noise_rng, 1), jax.random.fold_in(noise_rng, 2)
        latents = None
        if model.config.extensions.latent_dim:
            latents = jax.random.normal(latent_rng, (batch["motion"].shape[0], latent_samples,
                                                     model.config.extensions.latent_dim))
        inputs = _model_inputs(batch, window)
        data_window = clean_window = batch["motion"][:, self_fed_steps:self_fed_steps + window]
        if self_fed_steps:
            inputs["motion_window"] = self_fed_window(model, variables, batch, self_fed_steps,
                                                       self_fed_stride, jax.random.fold_in(latent_rng, 3))
            self_fed_last = inputs["motion_window"][:, -1]  # before any noise: where the model stands
            inputs["beats"] = batch["beats"][:, self_fed_steps:self_fed_steps + window + predict]
        if not deterministic:
            # (the tilts need self_fed_steps, ObjectiveConfig checks; at 0 the window is unchanged)
            inputs["motion_window"] = tilted_window(inputs["motion_window"], jax.random.fold_in(noise_rng, 4),
                                                    tilt_noise_deg, joint_turn_noise_deg)
            inputs["motion_window"] = height_shifted_window(
                noisy_window(inputs["motion_window"], noise_rng, input_noise), height_rng, height_noise)
            data_window = height_shifted_window(noisy_window(data_window, noise_rng, input_noise), height_rng,
                                                height_noise)
        targets = batch["motion"][:, window + self_fed_steps:window + self_fed_steps + predict]
        data_previous = batch["motion"][:, window + self_fed_steps - 1]  # clean: the data's own motion
        self_fed_targets, self_fed_previous = targets, data_previous
        if anchor_self_fed_root and self_fed_steps:  # moved together: the targets' frame changes stay the data's
            self_fed_targets = anchored_targets(targets, self_fed_last, data_previous)
            self_fed_previous = anchored_targets(data_previous[:, None], self_fed_last, data_previous)[:, 0]

        def chosen(model_inputs, model_targets):
            if latents is None:
                return None
            return nearest_latent(model, variables, model_inputs, model_targets, latents, latent_root_weight)

        _, loss, terms = _predict_and_score(model, variables, inputs, batch, self_fed_targets, weights,
                                            deterministic, {"dropout": generation_rng}, {"dropout": style_rng},
                                            self_fed_previous, chosen(inputs, self_fed_targets),
                                            first_change=not free_self_fed_step,  # needs self_fed_steps
                                            target_window=clean_window)
        terms.pop("total")
        if teacher_forced_weight:
            teacher_inputs = dict(inputs, motion_window=data_window)
            prediction = model.apply(variables, **teacher_inputs, deterministic=deterministic,
                                     rngs={"dropout": jax.random.fold_in(generation_rng, 1)},
                                     latent=chosen(teacher_inputs, targets))
            terms["teacher_forced"], _ = losses.pose_loss(prediction["prediction"], targets, weights,
                                                          data_window[:, -1], data_previous, window=data_window,
                                                          target_window=clean_window)
            loss = loss + teacher_forced_weight * terms["teacher_forced"]
        return loss, terms

    return loss_fn


def _predict_and_score(model, variables, inputs, batch, targets, weights, deterministic, rngs, style_rngs,
                       target_previous=None, latent=None, first_change=True, target_window=None):
    """-> (prediction (B, n, 221), total loss, terms) of the model on `inputs` against `targets`
    (whose frame changes start from target_previous, default the window's last frame; the first
    change scored or not by `first_change`; the excursion's window before them target_window,
    default the input window: rd_jax.model.losses.total_loss), with the
    triplet loss on the batch's music exemplar, positive and negative windows; a model with a
    latent predicts from the (B, z) `latent`."""
    outputs = model.apply(variables, **inputs, deterministic=deterministic, rngs=rngs, latent=latent)
    # Positive and negative windows share one encoder pass: half the kernel launches.
    contrast = model.apply(
        variables, jnp.concatenate([batch["music_positive"], batch["music_negative"]]),
        deterministic, method=RobustDancer.encode_music_style, rngs=style_rngs)
    positive, negative = jnp.split(contrast, 2)
    loss, terms = losses.total_loss(outputs["prediction"], targets, outputs["music_style"], positive, negative,
                                    weights, previous=inputs["motion_window"][:, -1], target_previous=target_previous,
                                    first_change=first_change, window=inputs["motion_window"],
                                    target_window=target_window)
    return outputs["prediction"], loss, terms


def evaluate_batch(model: RobustDancer, variables, batch: dict,
                   weights: losses.LossWeights = losses.LossWeights()):
    """The teacher-forced, deterministic forward of a sampler-layout batch with L = W + n frames
    -> (prediction (B, n, 221), total loss, {"rotation", "root", "contact", "triplet",
    "total"}), the terms a validation step averages; a model with a latent predicts from z = 0."""
    window = model.config.window
    targets = batch["motion"][:, window:window + model.config.predict]
    latent_dim = model.config.extensions.latent_dim
    latent = jnp.zeros((targets.shape[0], latent_dim)) if latent_dim else None
    return _predict_and_score(model, variables, _model_inputs(batch, window), batch, targets, weights, True,
                              None, None, latent=latent)
