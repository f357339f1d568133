"""Optimiser, train state and the jitted pure train / eval steps, independent of the model.

A loss function `loss_fn(params, batch, rng, deterministic) -> (loss, metrics)` (scalar loss,
dict of scalar metrics) is all the steps need; rd_jax.training.objective supplies Robust
Dancer's.
"""
from __future__ import annotations

from typing import Any, Callable

import flax.struct
import jax
import jax.numpy as jnp
import optax

from rd_jax.training import parallel

LossFn = Callable[[Any, dict, jax.Array, bool], tuple]


class TrainState(flax.struct.PyTreeNode):
    step: jax.Array  # int32 scalar: optimiser updates applied so far
    params: Any
    opt_state: Any


def learning_rate_schedule(config) -> optax.Schedule:
    """config.learning_rate, multiplied by config.lr_decay from each of config.lr_boundaries on
    (the update with count == boundary already uses the decayed rate)."""
    return optax.piecewise_constant_schedule(
        config.learning_rate, {int(boundary): config.lr_decay for boundary in config.lr_boundaries})


def clip_by_global_norm(max_norm: float) -> optax.GradientTransformation:
    """optax.clip_by_global_norm (same empty state, same trigger ‖g‖ < max_norm) with the clip
    applied as one multiplication, g · (max_norm / ‖g‖), where optax computes
    (g / ‖g‖) · max_norm behind a select.

    Why: XLA does not duplicate a division into several consumers, so optax's clipped gradient
    is materialised as one more parameter-sized array and read again by both of Adam's moment
    updates; a multiplication by a scalar fuses into them. The whole update then moves about a
    third of the memory (released model, 124.5 M parameters, same process: 0.41 -> 0.15 CPU-s
    per update). Unclipped steps are bitwise optax's; a clipped gradient differs by rounding
    (one rounding of max_norm / ‖g‖ more, at most an ulp or so per element).
    """
    def update(updates, state, params=None):
        del params
        norm = optax.global_norm(updates)
        scale = jnp.where(norm < max_norm, 1.0, max_norm / norm)
        return jax.tree.map(lambda t: t * scale.astype(t.dtype), updates), state

    return optax.GradientTransformation(optax.init_empty_state, update)


def make_optimizer(config) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam on the schedule (SPEC §3)."""
    return optax.chain(clip_by_global_norm(config.grad_clip_norm), optax.adam(learning_rate_schedule(config)))


def create_train_state(params, optimizer: optax.GradientTransformation) -> TrainState:
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=optimizer.init(params))


def step_rng(base_rng: jax.Array, step) -> jax.Array:
    """The dropout key of update `step`: a function of (base key, step) only, so a resumed run
    draws exactly the keys the uninterrupted one did."""
    return jax.random.fold_in(base_rng, step)


def make_train_step(loss_fn: LossFn, optimizer: optax.GradientTransformation, schedule: optax.Schedule,
                    mesh) -> Callable:
    """jit(train_step(state, batch, base_rng) -> (state, metrics)), state donated.

    The batch is sharded over the mesh's data axis; state and metrics are replicated, so the
    gradient mean over the global batch is all-reduced by XLA.
    """
    def train_step(state: TrainState, batch: dict, base_rng: jax.Array):
        grad_fn = jax.value_and_grad(lambda p: loss_fn(p, batch, step_rng(base_rng, state.step), False),
                                     has_aux=True)
        (loss, metrics), grads = grad_fn(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        metrics = dict(metrics, loss=loss, grad_norm=optax.global_norm(grads),
                       learning_rate=schedule(state.step))
        new_state = state.replace(step=state.step + 1, params=optax.apply_updates(state.params, updates),
                                  opt_state=opt_state)
        return new_state, metrics

    replicated = parallel.replicated(mesh)
    return jax.jit(train_step, in_shardings=(replicated, parallel.batch_sharded(mesh), replicated),
                   out_shardings=(replicated, replicated), donate_argnums=0)


def make_eval_step(loss_fn: LossFn) -> Callable:
    """jit(eval_step(params, batch) -> metrics): the teacher-forced loss without dropout."""
    def eval_step(params, batch):
        loss, metrics = loss_fn(params, batch, jax.random.key(0), True)
        return dict(metrics, loss=loss)
    return jax.jit(eval_step)
