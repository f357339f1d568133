"""Orbax checkpoints of a training run: parameters, optimiser state, step, base RNG key,
sampler state and the config, in `<workdir>/checkpoints/<step>/` (rd_jax.workdir).

Saves are atomic: orbax writes `<step>.orbax-checkpoint-tmp-*` and renames it once complete,
and unfinished temporary directories are never listed as checkpoints. The manager
(rd_jax.workdir.open_manager) keeps the last `keep` checkpoints plus the one with the lowest
validation loss.
"""
from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from rd_jax import workdir
from rd_jax.errors import CheckpointError
from rd_jax.training import config as config_lib


def save(manager: ocp.CheckpointManager, state, base_rng: jax.Array, sampler_state: dict, config: dict,
         validation_loss: float | None = None):
    """Write the checkpoint of `state` (a TrainState) at step int(state.step)."""
    step = int(state.step)
    progress = {"step": step, "rng": np.asarray(jax.random.key_data(base_rng)).tolist(),
                "sampler": sampler_state}
    manager.save(step, args=ocp.args.Composite(
        params=ocp.args.StandardSave(state.params), opt_state=ocp.args.StandardSave(state.opt_state),
        progress=ocp.args.JsonSave(progress), config=ocp.args.JsonSave(config)),
        metrics=None if validation_loss is None else {workdir.VALIDATION_METRIC: float(validation_loss)})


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
    workdir.require_same_config(config_lib.grouped_dict(saved), config_lib.grouped_dict(config), f"checkpoint {manager.directory / str(step)} was written with a "
                                "different config", "; use a new --workdir or the original settings",
                                defaults=config_lib.field_defaults())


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
            workdir.quiet_orbax_leftovers()  # the failed read's other coroutines, printed at exit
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
