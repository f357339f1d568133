"""A run's working directory: the layout `train` writes and everything that reads it back.

    <workdir>/config.json          the run's config (TrainConfig.to_dict())
    <workdir>/metrics.jsonl        training metrics, one JSON record per logged step
    <workdir>/checkpoints/<step>/  orbax checkpoints (written by rd_jax.training.checkpoint, or
                                   parameters and config only by save_model)
    <workdir>/style_seeds.npz      stored seeds per genre (rd_jax.data.seeds)
    <workdir>/release.json         only in a workdir written by `import-release`: a model to
                                   generate with or fine-tune from, not a run to resume

Training and generation both stand on this module: the checkpoint manager, the comparison of
a saved config with another, and loading a run's parameters for inference.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers

from rd_jax.errors import CheckpointError
from rd_jax.model.config import ModelConfig
from rd_jax.model.robust_dancer import RobustDancer, init_params

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
CHECKPOINT_DIR = "checkpoints"
VALIDATION_METRIC = "validation_loss"
# Written by `import-release` into the workdirs it makes (rd_jax.release_import): a model to
# generate with or to fine-tune from (train --init-from), not a training run to resume.
IMPORTED_MARKER = "release.json"
# Fields that may differ between a run and its resumption because they do not change its
# trajectory: the length (the learning-rate boundaries are absolute steps), the cadence of
# logging, validation and checkpoints, and the default rollout settings.
RESUMABLE_FIELDS = ("steps", "log_every", "eval_every", "checkpoint_every", "keep_checkpoints", "rollout")


# What orbax warns about (through absl logging) that is by design here: checkpoints between
# validations carry no metric, and generation opens the checkpoints read-only.
_EXPECTED_ORBAX_WARNINGS = ("did not provide metrics", "Given directory is read only")


class _SkipExpectedOrbaxWarnings(logging.Filter):
    def filter(self, record):
        return not any(text in record.getMessage() for text in _EXPECTED_ORBAX_WARNINGS)


logging.getLogger("absl").addFilter(_SkipExpectedOrbaxWarnings())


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
        enable_async_checkpointing=False, create=not read_only, read_only=read_only,
        save_interval_steps=0 if read_only else 1)  # what orbax sets itself, with a warning, for read-only
    return ocp.CheckpointManager(checkpoint_directory(workdir), options=options)


def config_differences(saved: dict, current: dict, prefix: str = "", defaults: dict | None = None) -> list[str]:
    """Dotted names of fields whose values differ between two `to_dict()` trees, except
    RESUMABLE_FIELDS at the top level. `defaults`, a tree of the same kind holding every
    field's default (rd_jax.training.config.field_defaults()), makes a field one side lacks
    count as its default: a config written before the field existed means it, so such runs
    still resume and load."""
    defaults = defaults or {}
    differences = []
    for name in sorted(set(saved) | set(current)):
        if not prefix and name in RESUMABLE_FIELDS:
            continue
        a, b = saved.get(name, defaults.get(name)), current.get(name, defaults.get(name))
        if isinstance(a, dict) and isinstance(b, dict):
            nested = defaults.get(name)
            differences += config_differences(a, b, f"{prefix}{name}.", nested if isinstance(nested, dict) else None)
        elif a != b:
            differences.append(f"{prefix}{name}: {_short(a)} -> {_short(b)}")
    return differences


def _short(value, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 5] + " ...]"


def require_same_config(saved: dict, current: dict, mismatch: str, advice: str = "", defaults: dict | None = None):
    """CheckpointError "<mismatch> (<differences>)<advice>" unless the two configs agree
    (config_differences, with fields either lacks counting as their `defaults`)."""
    differences = config_differences(saved, current, defaults=defaults)
    if differences:
        raise CheckpointError(f"{mismatch} ({'; '.join(differences)}){advice}")


def read_run_config(workdir) -> dict | None:
    """`<workdir>/config.json`, or None when the workdir has none; CheckpointError if unreadable."""
    path = pathlib.Path(workdir) / CONFIG_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{path} is not valid JSON ({error})") from None


def save_model(workdir, params, config: dict, step: int = 0):
    """Write a checkpoint of parameters and config only (no optimiser or sampler state) at
    `step`: what generation and `train --init-from` read, e.g. an imported model's."""
    manager = open_manager(workdir)
    manager.save(step, args=ocp.args.Composite(params=ocp.args.StandardSave(params),
                                               config=ocp.args.JsonSave(config)))
    manager.wait_until_finished()
    manager.close()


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


def load_checkpoint_for_inference(workdir, which: str = "best", config_defaults: dict | None = None,
                                  normalize=None) -> InferenceCheckpoint:
    """Parameters and model config of a run, checked against each other, for generation.

    Raises CheckpointError naming the checkpoint when there is none, when its model config
    cannot be read by this version, when `<workdir>/config.json` describes a different run (a
    field either lacks counting as its value in `config_defaults`, see config_differences: a
    resumed run's config.json can be newer than its early checkpoints), or when the stored
    parameters do not have the shapes the config's model needs. `normalize` (dict -> dict,
    rd_jax.training.config.grouped_dict) brings both configs to today's layout first (a run
    resumed by a newer version has configs of both), and the returned config is in it.
    """
    params, saved, step = load_params(workdir, which)
    normalize = normalize or (lambda config: config)
    saved = normalize(saved)
    where = checkpoint_directory(workdir) / str(step)
    try:
        model_config = ModelConfig.from_dict(saved["model"])
    except (ValueError, TypeError, KeyError) as error:
        raise CheckpointError(f"checkpoint {where}: its config does not fit this version ({error})") from None
    run_config = read_run_config(workdir)
    if run_config is not None:
        run_config = normalize(run_config)
        require_same_config(run_config, saved, f"checkpoint {where} does not match {pathlib.Path(workdir) / CONFIG_FILE}",
                            defaults=config_defaults)
        if "rollout" in run_config:  # a resumable field: the run's latest word on how to roll it out
            saved = {**saved, "rollout": run_config["rollout"]}
    model = RobustDancer(model_config)
    # parameter shapes do not depend on the history length: the shortest that gives one key
    history_frames = model_config.key_window + model_config.predict
    expected = jax.eval_shape(lambda rng: init_params(model, rng, history_frames), jax.random.key(0))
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
    return InferenceCheckpoint(model_config, params, saved, step)
