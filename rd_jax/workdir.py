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
import re
import sys
import types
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


def quiet_orbax_leftovers():
    """After a failed restore orbax's other read coroutines are dropped unfinished; Python then
    prints each of them ("Exception ignored in: <coroutine ...>", RuntimeError: Event loop is
    closed, ImportError at shutdown), during the restore and long after it. From now on such
    leftovers of orbax's asyncio readers are not printed; any other unraisable error still is.
    Returns the hook it wraps, for a caller to put back once a read went well."""
    previous = sys.unraisablehook
    if getattr(previous, "_rd_jax_quiet", False):
        return previous

    def hook(unraisable):
        frames = []
        trace = unraisable.exc_traceback
        while trace is not None:
            frames.append(trace.tb_frame.f_code.co_filename)
            trace = trace.tb_next
        leftover = isinstance(unraisable.object, types.CoroutineType) or any(
            part in name for name in frames for part in ("/orbax/", "/asyncio/", "tensorstore"))
        if not leftover:
            previous(unraisable)

    hook._rd_jax_quiet = True
    sys.unraisablehook = hook
    return previous


def _json_files(step_directory: pathlib.Path):
    """The metadata files of a checkpoint that hold JSON (not the array data)."""
    for path in sorted(step_directory.rglob("*")):
        if path.is_file() and "d" not in path.relative_to(step_directory).parts[:-1] \
                and not path.name.endswith(".ocdbt") and path.name != "commit_success.txt":
            yield path


def damage_of(step_directory, error) -> str:
    """Which file of checkpoint `step_directory` made reading it fail with `error`, and how, as
    far as can be told: a JSON metadata file that does not parse, an array data file shorter
    than the checkpoint's index needs, else the reader's own first line."""
    step_directory = pathlib.Path(step_directory)
    for path in _json_files(step_directory):
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError):
            continue
        if text.lstrip()[:1] in ("{", "["):
            try:
                json.loads(text)
            except json.JSONDecodeError as problem:
                return f"{path} is truncated or corrupt (not valid JSON: {problem})"
    chain, cause = [], error
    while cause is not None and len(chain) < 5:
        chain.append(cause)
        cause = cause.__cause__ or cause.__context__
    text = " ".join(str(item) for item in chain)
    size = re.search(r'Error reading "([^"]+)".*?not valid for value of size (\d+)', text)
    if size:
        array, length = size.group(1).split("/")[0], int(size.group(2))
        truncated = [path for path in step_directory.rglob("*")
                     if path.is_file() and path.parent.name == "d" and path.stat().st_size == length]
        where = truncated[0] if len(truncated) == 1 else "one of its array data files"
        return f"{where} is truncated ({length} bytes; reading parameter {array} needs bytes past its end)"
    first = next((line.strip() for item in chain for line in str(item).splitlines() if line.strip()), "")
    return f"unreadable ({type(chain[-1]).__name__}: {first[:300]})"


def damaged_checkpoint_error(workdir, step, steps, error) -> CheckpointError:
    """The one-line CheckpointError for a checkpoint that exists but cannot be read: which file
    is damaged (damage_of) and which other checkpoints of the workdir `--step` can choose."""
    quiet_orbax_leftovers()
    where = checkpoint_directory(workdir) / str(step)
    others = [other for other in sorted(steps) if other != step]
    choice = (f"the workdir's other checkpoints can be chosen with --step ({', '.join(map(str, others))})" if others
              else "the workdir holds no other checkpoint")
    return CheckpointError(f"checkpoint {where} is damaged: {damage_of(where, error)}; {choice}")


def load_params(workdir, which: str = "best"):
    """(params, config dict, step) of the run in `workdir`: which = "best" (lowest validation
    loss, else the latest), "latest", or a step number as a string. Parameters come back as
    host-local arrays, for generation and evaluation."""
    directory = checkpoint_directory(workdir)
    if not directory.is_dir():
        raise CheckpointError(f"{workdir} holds no checkpoints (expected {directory})")
    manager = open_manager(workdir, read_only=True)
    steps = list(manager.all_steps())
    if which == "best":
        try:
            step = manager.best_step() or manager.latest_step()
        except Exception:  # a damaged metrics record: the latest then (each step's own is read below)
            step = manager.latest_step()
    elif which == "latest":
        step = manager.latest_step()
    elif which.isdigit() and int(which) in steps:
        step = int(which)
    else:
        raise CheckpointError(f"no checkpoint {which!r} in {directory}; steps: {steps}")
    if step is None:
        raise CheckpointError(f"{directory} holds no complete checkpoint")
    previous_hook = quiet_orbax_leftovers()  # before the read: a failed one prints from its threads
    try:
        restored = manager.restore(step, args=ocp.args.Composite(
            params=ocp.args.StandardRestore(), config=ocp.args.JsonRestore()))
        params = jax.tree.map(jnp.asarray, restored.params)
        config = restored.config
        if not isinstance(config, dict):
            raise ValueError(f"its config record is {type(config).__name__}, not a JSON object")
    except (KeyboardInterrupt, CheckpointError):
        raise
    except Exception as error:  # orbax / tensorstore raise many types (a bare Exception too)
        raise damaged_checkpoint_error(workdir, step, steps, error) from None  # still quiet: they may print later
    sys.unraisablehook = previous_hook
    return params, config, step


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
