"""Training Robust Dancer on a preprocessed cache, resumably (the `train` command).

Workdir layout (rd_jax.workdir): `config.json` (the run's config), `metrics.jsonl` (one JSON
record per logged step: training metrics, and `validation_*` records every eval_every steps),
`checkpoints/` (orbax, see rd_jax.training.checkpoint), `style_seeds.npz` (see rd_jax.data.seeds).
Rerunning the same command resumes from the newest readable checkpoint and reproduces the
uninterrupted run bit for bit.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import pathlib
import shutil
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import tqdm

from rd_jax import workdir as workdir_lib
from rd_jax.data import files, seeds
from rd_jax.errors import CheckpointError, UserError
from rd_jax.model.robust_dancer import RobustDancer, init_params as init_model_params
from rd_jax.progress import progress_bar
from rd_jax.training import checkpoint, config as config_lib, objective, parallel, state as state_lib


class MetricsLog:
    """Append-only JSON lines. Opening it for a run resumed at `resume_step` drops the records
    of later steps (written before an interruption; the resumed run writes them again) and a
    line cut short by a kill."""

    def __init__(self, path: pathlib.Path, resume_step: int):
        kept = []
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    record = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if record.get("step", 0) <= resume_step:
                    kept.append(line + "\n")
        files.atomic_write_text(path, "".join(kept))
        self._file = open(path, "a")
        self._tensorboard = _tensorboard_writer(path.parent)

    def write(self, record: dict):
        # json writes floats with repr, which round-trips float64 exactly.
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tensorboard is not None:
            for name, value in record.items():
                if name != "step":
                    self._tensorboard.add_scalar(name, value, record["step"])

    def close(self):
        self._file.close()
        if self._tensorboard is not None:
            self._tensorboard.close()


def _tensorboard_writer(workdir: pathlib.Path):
    """A tensorboardX SummaryWriter when that package is installed (it is optional)."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(workdir / "tensorboard"))


def check_workdir_config(workdir: pathlib.Path, config: dict):
    """A workdir belongs to one run: refuse a config that differs from the one it was started
    with (except the fields that may change on resume, see rd_jax.workdir.RESUMABLE_FIELDS)."""
    saved = workdir_lib.read_run_config(workdir)
    if saved is not None:  # in today's layout, also when written before the config groups existed
        workdir_lib.require_same_config(config_lib.grouped_dict(saved), config_lib.grouped_dict(config),
                                        f"{workdir} holds a run with a different config",
                                        "; use a new --workdir or the original settings",
                                        defaults=config_lib.field_defaults())


def evaluate(eval_step, params, sampler, data_config, mesh) -> dict:
    """Teacher-forced validation metrics, averaged over every sample of the validation split."""
    totals, count = {}, 0
    batches = sampler.validation_batches(data_config.validation_split, data_config.validation_batch_size)
    for batch in progress_bar(batches, enabled=jax.process_index() == 0, desc="validation", unit="batch",
                              leave=False):
        size = len(batch["style"])
        for name, value in jax.device_get(eval_step(params, parallel.place_batch(batch, mesh))).items():
            totals[name] = totals.get(name, 0.0) + float(value) * size
        count += size
    if count == 0:
        raise ValueError(f"the {data_config.validation_split!r} split has no validation samples")
    return {name: total / count for name, total in totals.items()}


def make_sampler(dataset, config: config_lib.TrainConfig):
    """The training split's Sampler, the validation split checked too (sampler.training_sampler):
    a split the run cannot use fails here, before any compilation."""
    from rd_jax.data.sampler import training_sampler
    c = config.model
    return training_sampler(dataset, validation_split=config.data.validation_split, batch_size=config.batch_size,
                            seed=config.seed, paired=config.data.paired, history_frames=config.data.history_frames,
                            mirror=config.data.mirror, window=c.window, predict=c.predict + config.objective.self_fed_steps,
                            beat_cap=c.beat_cap, time_warp=config.data.time_warp)


@contextlib.contextmanager
def _removed_if_refused(workdir: pathlib.Path):
    """Create `workdir` for the setup in the block; when the block refuses the run (a
    UserError) and the workdir, or a folder above it, did not exist before, remove what was
    created, so a refused run leaves nothing behind. A pre-existing workdir is never removed."""
    created = next((folder for folder in reversed((workdir, *workdir.parents)) if not folder.exists()), None)
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        yield
    except UserError:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise


def config_loss_fn(model: RobustDancer, config: config_lib.TrainConfig):
    """The training objective (rd_jax.training.objective.make_loss_fn) that `config` asks for."""
    return objective.make_loss_fn(model, config.objective)


def train_and_evaluate(config: config_lib.TrainConfig, workdir, dataset,
                       devices: Sequence[jax.Device] | None = None) -> dict:
    """Train to config.steps in `workdir`, resuming from its newest readable checkpoint.

    dataset: an rd_jax.data.cache Dataset. devices: the data-parallel devices (default all).
    Returns the last validation metrics.
    """
    workdir = pathlib.Path(workdir)
    if (workdir / workdir_lib.IMPORTED_MARKER).exists():
        raise CheckpointError(f"{workdir} holds an imported model, not a training run; fine-tune it "
                              f"in a new workdir with --init-from {workdir}")
    config = config_lib.with_feature_statistics(config, dataset.stats)
    config_dict = config.to_dict()
    check_workdir_config(workdir, config_dict)
    primary = jax.process_index() == 0

    mesh = parallel.make_mesh(devices)
    parallel.check_batch_size(config.batch_size, mesh)
    sampler = make_sampler(dataset, config)
    if primary:
        tqdm.tqdm.write(f"training on {mesh.size} {mesh.devices.flat[0].platform} device(s) "
                        f"in {jax.process_count()} process(es)")
    replicated = parallel.replicated(mesh)
    model = RobustDancer(config.model)
    loss_fn = config_loss_fn(model, config)
    optimizer = state_lib.make_optimizer(config)
    schedule = state_lib.learning_rate_schedule(config)

    init_rng, base_rng = jax.random.split(jax.random.key(config.seed))
    init_params = lambda rng: init_model_params(model, rng, config.data.history_frames)
    abstract_params = jax.eval_shape(init_params, init_rng)
    abstract_opt_state = jax.eval_shape(optimizer.init, abstract_params)

    with _removed_if_refused(workdir):  # the refusals that need the workdir: its checkpoints, --init-from
        manager = workdir_lib.open_manager(workdir, config.keep_checkpoints)
        restored = checkpoint.restore_latest(manager, abstract_params, abstract_opt_state, config_dict, replicated)
        start = initial_params(config.init_from, abstract_params) if restored is None and config.init_from else None
    if start is not None:
        create = lambda params: state_lib.create_train_state(params, optimizer)
        train_state = jax.jit(create, out_shardings=replicated)(start)
    elif restored is None:
        create = lambda rng: state_lib.create_train_state(init_params(rng), optimizer)
        train_state = jax.jit(create, out_shardings=replicated)(init_rng)
    else:
        train_state = state_lib.TrainState(step=jax.device_put(jnp.int32(restored.step), replicated),
                                           params=restored.params, opt_state=restored.opt_state)
        base_rng = restored.base_rng
        sampler.restore(restored.sampler_state)
    start_step = 0 if restored is None else restored.step
    if primary and restored is not None:
        tqdm.tqdm.write(f"resumed from step {start_step}")
    base_rng = jax.device_put(base_rng, replicated)
    if primary:
        files.atomic_write_text(workdir / workdir_lib.CONFIG_FILE, json.dumps(config_dict, indent=2) + "\n")
        if not (workdir / seeds.STYLE_SEEDS_FILE).exists():
            # Lets `generate` condition on a genre without the training data at hand.
            seeds.save_style_seeds(dataset, workdir / seeds.STYLE_SEEDS_FILE, window=config.model.window)
        log = MetricsLog(workdir / workdir_lib.METRICS_FILE, start_step)

    train_step = state_lib.make_train_step(loss_fn, optimizer, schedule, mesh)
    eval_step = state_lib.make_eval_step(loss_fn)
    validation = {}
    bar = progress_bar(total=config.steps, initial=start_step, enabled=primary, unit="step", desc="train")
    for step in range(start_step, config.steps):
        batch = parallel.place_batch(sampler.next_batch(), mesh)
        train_state, metrics = train_step(train_state, batch, base_rng)
        done = step + 1
        last = done == config.steps
        validating = done % config.eval_every == 0 or last
        saving = validating or done % config.checkpoint_every == 0
        if done % config.log_every == 0 or last:
            record = {name: float(value) for name, value in jax.device_get(metrics).items()}
            bar.set_postfix(loss=f"{record['loss']:.4f}", refresh=False)
            if primary:
                log.write({"step": done, **record})
        if (done % config.log_every == 0 or saving) and not np.isfinite(float(metrics["loss"])):
            # Never checkpoint a diverged state over the good ones.
            raise FloatingPointError(f"training loss is {float(metrics['loss'])} at step {done}; the last "
                                     f"checkpoint is at step {manager.latest_step()} in {workdir}")
        validation_loss = None
        if validating:
            validation = evaluate(eval_step, train_state.params, sampler, config.data, mesh)
            validation_loss = validation["loss"]
            if primary:
                log.write({"step": done, **{f"validation_{name}": value for name, value in validation.items()}})
        if saving:
            checkpoint.save(manager, train_state, base_rng, sampler.state(), config_dict, validation_loss)
        bar.update(1)
    bar.close()
    manager.wait_until_finished()
    manager.close()
    if primary:
        log.close()
    return validation


def initial_params(workdir, abstract_params):
    """The best checkpoint's parameters of `workdir` (--init-from), which must have the shapes
    of `abstract_params`; CheckpointError otherwise."""
    loaded = workdir_lib.load_checkpoint_for_inference(workdir, config_defaults=config_lib.field_defaults(),
                                                        normalize=config_lib.grouped_dict)
    shapes = lambda tree: {jax.tree_util.keystr(path): tuple(leaf.shape)
                           for path, leaf in jax.tree_util.tree_leaves_with_path(tree)}
    wanted, found = shapes(abstract_params), shapes(loaded.params)
    if wanted != found:
        differ = sorted(name for name in set(wanted) | set(found) if wanted.get(name) != found.get(name))
        raise CheckpointError(f"--init-from {workdir}: its parameters do not fit this run's model "
                              f"({len(differ)} differ, e.g. {differ[0]})")
    return loaded.params


def build_config(name: str, overrides: Sequence[str], steps: int | None = None,
                 init_from=None) -> config_lib.TrainConfig:
    """Preset `name` with --init-from's model config, then the `--set` overrides and --steps."""
    overrides = list(overrides) + ([] if steps is None else [f"steps={steps}"])
    try:
        preset = config_lib.get_preset(name)
        if init_from is not None:
            source = workdir_lib.load_checkpoint_for_inference(init_from, config_defaults=config_lib.field_defaults(),
                                                               normalize=config_lib.grouped_dict)
            preset = dataclasses.replace(preset, model=source.model_config,
                                         init_from=str(pathlib.Path(init_from).absolute()))
        return config_lib.apply_overrides(preset, overrides)
    except CheckpointError as error:
        raise UserError(f"--init-from: {error}") from None
    except (ValueError, TypeError) as error:
        raise UserError(str(error)) from None


def train(config: config_lib.TrainConfig, data_dir, workdir) -> dict:
    """Train `config` on the cache in `data_dir` into `workdir` (see train_and_evaluate), after
    starting jax.distributed when a multi-host launch asks for it. A diverged run raises a
    UserError naming the last good checkpoint. Returns the last validation metrics."""
    parallel.initialize_distributed()
    from rd_jax.data.cache import load_cache
    dataset = load_cache(data_dir, beat_cap=config.model.beat_cap)  # raises DataError, a UserError
    try:
        return train_and_evaluate(config, workdir, dataset)
    except FloatingPointError as error:  # diverged: the message names the last good checkpoint
        raise UserError(f"training diverged: {error}") from None
