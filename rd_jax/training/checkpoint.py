"""Orbax checkpoints of a training run: parameters, optimiser state, step, base RNG key,
sampler state and the config, in `<workdir>/checkpoints/<step>/`.

Saves are atomic: orbax writes `<step>.orbax-checkpoint-tmp-*` and renames it once complete,
and unfinished temporary directories are never listed as checkpoints. The manager keeps the
last `keep` checkpoints plus the one with the lowest validation loss.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers

from rd_jax.model.robust_dancer import RobustDancer
from rd_jax.training import objective
from rd_jax.training.config import TrainConfig, config_differences

CHECKPOINT_DIR = "checkpoints"
VALIDATION_METRIC = "validation_loss"
# Written by `import-release` into the workdirs it makes: a model to generate with or to
# fine-tune from (train --init-from), not a training run to resume.
IMPORTED_MARKER = "release.json"


class CheckpointError(Exception):
    """No usable checkpoint, or one that belongs to a different config."""


class _SkipMissingMetricWarning(logging.Filter):
    # Checkpoints between validations carry no metric by design; orbax warns about each one.
    def filter(self, record):
        return "did not provide metrics" not in record.getMessage()


logging.getLogger("absl").addFilter(_SkipMissingMetricWarning())


def checkpoint_directory(workdir) -> pathlib.Path:
    return pathlib.Path(workdir).absolute() / CHECKPOINT_DIR


def open_manager(workdir, keep: int = 3, *, read_only: bool = False) -> ocp.CheckpointManager:
    """CheckpointManager keeping the `keep` newest checkpoints and the best by validation loss."""
    validation_loss = lambda metrics: metrics[VALIDATION_METRIC]
    preservation = checkpoint_managers.AnyPreservationPolicy([
        checkpoint_managers.LatestN(n=keep),
        # reverse=True sorts descending, so the kept tail holds the lowest loss.
        checkpoint_managers.BestN(get_metric_fn=validation_loss, reverse=True, n=1,
                                  keep_checkpoints_without_metrics=False),
    ])
    options = ocp.CheckpointManagerOptions(
        best_fn=validation_loss, best_mode="min", preservation_policy=None if read_only else preservation,
        # Synchronous: the next train step donates the state buffers being saved.
        enable_async_checkpointing=False, create=not read_only, read_only=read_only)
    return ocp.CheckpointManager(checkpoint_directory(workdir), options=options)


def save(manager: ocp.CheckpointManager, state, base_rng: jax.Array, sampler_state: dict, config: dict,
         validation_loss: float | None = None):
    """Write the checkpoint of `state` (a TrainState) at step int(state.step)."""
    step = int(state.step)
    progress = {"step": step, "rng": np.asarray(jax.random.key_data(base_rng)).tolist(),
                "sampler": sampler_state}
    manager.save(step, args=ocp.args.Composite(
        params=ocp.args.StandardSave(state.params), opt_state=ocp.args.StandardSave(state.opt_state),
        progress=ocp.args.JsonSave(progress), config=ocp.args.JsonSave(config)),
        metrics=None if validation_loss is None else {VALIDATION_METRIC: float(validation_loss)})


def save_model(workdir, params, config: dict, step: int = 0):
    """Write a checkpoint of parameters and config only (no optimiser or sampler state) at
    `step`: what generation and `train --init-from` read, e.g. an imported model's."""
    manager = open_manager(workdir)
    manager.save(step, args=ocp.args.Composite(params=ocp.args.StandardSave(params),
                                               config=ocp.args.JsonSave(config)))
    manager.wait_until_finished()
    manager.close()


@dataclasses.dataclass(frozen=True)
class Restored:
    step: int
    params: Any
    opt_state: Any
    base_rng: jax.Array
    sampler_state: dict


def _abstract(tree, sharding):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def _check_config(manager, step: int, config: dict):
    saved = manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore())).config
    differences = config_differences(saved, config)
    if differences:
        raise CheckpointError(
            f"checkpoint {manager.directory / str(step)} was written with a different config "
            f"({'; '.join(differences)}); use a new --workdir or the original settings")


def restore_latest(manager: ocp.CheckpointManager, params_like, opt_state_like, config: dict,
                   sharding) -> Restored | None:
    """The newest readable checkpoint, placed with `sharding`; None when there is none at all.

    An unreadable newest checkpoint gives a warning and falls back to the previous one; if
    checkpoints exist but none is readable, or the config differs, raises CheckpointError.
    `params_like` / `opt_state_like` give the tree structure (arrays or ShapeDtypeStructs).
    """
    steps = sorted(manager.all_steps(), reverse=True)
    failures = []
    for step in steps:
        try:
            _check_config(manager, step, config)
            restored = manager.restore(step, args=ocp.args.Composite(
                params=ocp.args.StandardRestore(_abstract(params_like, sharding)),
                opt_state=ocp.args.StandardRestore(_abstract(opt_state_like, sharding)),
                progress=ocp.args.JsonRestore()))
            progress = restored.progress
            if progress["step"] != step:
                raise ValueError(f"its progress record says step {progress['step']}")
        except CheckpointError:
            raise
        except Exception as error:  # orbax/tensorstore raise many types for damaged files
            failures.append(f"{manager.directory / str(step)}: {type(error).__name__}: {error}")
            warnings.warn(f"checkpoint {manager.directory / str(step)} is unreadable "
                          f"({type(error).__name__}: {str(error)[:200]}); trying an earlier one")
            continue
        base_rng = jax.random.wrap_key_data(np.asarray(progress["rng"], dtype=np.uint32))
        return Restored(step=step, params=restored.params, opt_state=restored.opt_state,
                        base_rng=base_rng, sampler_state=progress["sampler"])
    if failures:
        raise CheckpointError("no readable checkpoint; refusing to start from scratch over them:\n  "
                              + "\n  ".join(failures))
    return None


def load_params(workdir, which: str = "best"):
    """(params, config dict, step) of the run in `workdir`: which = "best" (lowest validation
    loss, else the latest), "latest", or a step number as a string. Parameters come back as
    host-local arrays, for generation and evaluation."""
    directory = checkpoint_directory(workdir)
    if not directory.is_dir():
        raise CheckpointError(f"{workdir} holds no checkpoints (expected {directory})")
    manager = open_manager(workdir, read_only=True)
    if which == "best":
        step = manager.best_step() or manager.latest_step()
    elif which == "latest":
        step = manager.latest_step()
    elif which.isdigit() and int(which) in manager.all_steps():
        step = int(which)
    else:
        raise CheckpointError(f"no checkpoint {which!r} in {directory}; steps: {manager.all_steps()}")
    if step is None:
        raise CheckpointError(f"{directory} holds no complete checkpoint")
    restored = manager.restore(step, args=ocp.args.Composite(
        params=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()))
    params = jax.tree.map(jnp.asarray, restored.params)
    return params, restored.config, step


@dataclasses.dataclass(frozen=True)
class InferenceCheckpoint:
    model_config: Any  # rd_jax.model.ModelConfig of the run
    params: Any        # the "params" collection
    config: dict       # the run's TrainConfig.to_dict()
    step: int


def load_checkpoint_for_inference(workdir, which: str = "best") -> InferenceCheckpoint:
    """Parameters and model config of a run, checked against each other, for generation.

    Raises CheckpointError naming the checkpoint when there is none, when its config cannot be
    read by this version, when `<workdir>/config.json` describes a different run, or when the
    stored parameters do not have the shapes the config's model needs.
    """
    params, saved, step = load_params(workdir, which)
    where = checkpoint_directory(workdir) / str(step)
    try:
        train_config = TrainConfig.from_dict(saved)
    except (ValueError, TypeError, KeyError) as error:
        raise CheckpointError(f"checkpoint {where}: its config does not fit this version ({error})") from None
    run_config = pathlib.Path(workdir) / "config.json"
    if run_config.is_file():
        try:
            differences = config_differences(json.loads(run_config.read_text()), saved)
        except json.JSONDecodeError as error:
            raise CheckpointError(f"{run_config} is not valid JSON ({error})") from None
        if differences:
            raise CheckpointError(f"checkpoint {where} does not match {run_config} ({'; '.join(differences)})")
    model = RobustDancer(train_config.model)
    expected = jax.eval_shape(lambda rng: objective.init_params(model, rng, train_config.data.history_frames),
                              jax.random.key(0))
    expected_leaves = {jax.tree_util.keystr(path): leaf.shape
                       for path, leaf in jax.tree_util.tree_leaves_with_path(expected)}
    stored_leaves = {jax.tree_util.keystr(path): leaf.shape
                     for path, leaf in jax.tree_util.tree_leaves_with_path(params)}
    if expected_leaves != stored_leaves:
        mismatched = sorted(name for name in set(expected_leaves) | set(stored_leaves)
                            if expected_leaves.get(name) != stored_leaves.get(name))
        details = ", ".join(f"{name}: stored {stored_leaves.get(name)}, config needs {expected_leaves.get(name)}"
                            for name in mismatched[:3])
        raise CheckpointError(f"checkpoint {where}: parameters do not match its model config "
                              f"({len(mismatched)} differ: {details})")
    return InferenceCheckpoint(train_config.model, params, saved, step)
