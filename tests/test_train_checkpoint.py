"""Orbax checkpoints: exact round trip, last-N-plus-best retention, atomicity, damaged files."""
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rd_jax import workdir as workdir_lib
from rd_jax.training import checkpoint, config as config_lib, parallel, state as state_lib

CONFIG = config_lib.get_preset("tiny").to_dict()


def toy_state(seed=0, step=0):
    rng = np.random.default_rng(seed)
    params = {"dense": {"kernel": jnp.asarray(rng.normal(size=(4, 3)), jnp.float32),
                        "bias": jnp.asarray(rng.normal(size=3), jnp.float32)}}
    optimizer = state_lib.make_optimizer(config_lib.get_preset("tiny"))
    state = state_lib.create_train_state(params, optimizer)
    # One real update so the Adam moments and count are non-trivial.
    grads = jax.tree.map(lambda p: p * 0.5 + 0.1, params)
    updates, opt_state = optimizer.update(grads, state.opt_state, params)
    return state.replace(step=jnp.int32(step), params=jax.tree.map(jnp.add, params, updates), opt_state=opt_state)


def restore(workdir, state, config=CONFIG):
    manager = workdir_lib.open_manager(workdir, keep=2)
    return checkpoint.restore_latest(manager, state.params, state.opt_state, config,
                                     parallel.replicated(parallel.make_mesh()))


def save_steps(workdir, steps, validation_losses=None):
    manager = workdir_lib.open_manager(workdir, keep=2)
    validation_losses = validation_losses or {}
    for step in steps:
        checkpoint.save(manager, toy_state(seed=step, step=step), jax.random.key(step),
                        {"position": step, "order": [step, 1]}, CONFIG, validation_losses.get(step))
    manager.close()


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_round_trip_is_exact(tmp_path):
    save_steps(tmp_path, [5])
    original = toy_state(seed=5, step=5)
    restored = restore(tmp_path, original)
    assert restored.step == 5
    assert_trees_equal(restored.params, original.params)
    assert_trees_equal(restored.opt_state, original.opt_state)
    np.testing.assert_array_equal(jax.random.key_data(restored.base_rng), jax.random.key_data(jax.random.key(5)))
    assert restored.sampler_state == {"position": 5, "order": [5, 1]}
    params, config, step = workdir_lib.load_params(tmp_path, "latest")
    assert step == 5 and config == CONFIG
    assert_trees_equal(params, original.params)


def test_empty_workdir_restores_nothing(tmp_path):
    assert restore(tmp_path, toy_state()) is None


def test_keeps_the_last_two_plus_the_best_by_validation_loss(tmp_path):
    save_steps(tmp_path, range(1, 8), validation_losses={2: 0.1, 4: 0.5, 6: 0.9})
    manager = workdir_lib.open_manager(tmp_path, keep=2)
    assert sorted(manager.all_steps()) == [2, 6, 7]
    assert manager.best_step() == 2
    assert workdir_lib.load_params(tmp_path, "best")[2] == 2


def test_unfinished_temporary_save_is_not_a_checkpoint(tmp_path):
    save_steps(tmp_path, [3])
    # What an interrupted orbax save leaves: a temporary directory, never renamed to "8".
    partial = workdir_lib.checkpoint_directory(tmp_path) / "8.orbax-checkpoint-tmp-1700000000"
    (partial / "params").mkdir(parents=True)
    (partial / "params" / "manifest.ocdbt").write_bytes(b"\0" * 10)
    assert restore(tmp_path, toy_state()).step == 3


def corrupt(step_directory: pathlib.Path):
    for path in step_directory.rglob("*"):
        if path.is_file():
            path.write_bytes(b"garbage")


def test_corrupt_newest_checkpoint_falls_back_with_a_warning(tmp_path):
    save_steps(tmp_path, [3, 6])
    corrupt(workdir_lib.checkpoint_directory(tmp_path) / "6")
    with pytest.warns(UserWarning, match="6 is unreadable"):
        restored = restore(tmp_path, toy_state())
    assert restored.step == 3
    assert_trees_equal(restored.params, toy_state(seed=3).params)


def test_only_corrupt_checkpoints_is_an_error_not_a_fresh_start(tmp_path):
    save_steps(tmp_path, [3])
    corrupt(workdir_lib.checkpoint_directory(tmp_path) / "3")
    with pytest.warns(UserWarning), pytest.raises(checkpoint.CheckpointError, match="no readable checkpoint"):
        restore(tmp_path, toy_state())


def test_checkpoint_of_another_config_is_refused(tmp_path):
    save_steps(tmp_path, [3])
    other = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["model.fusion=mt"]).to_dict()
    with pytest.raises(checkpoint.CheckpointError, match="different config.*model.fusion: 'cln' -> 'mt'"):
        restore(tmp_path, toy_state(), config=other)
    # A longer run of the same config resumes.
    longer = config_lib.apply_overrides(config_lib.get_preset("tiny"), ["steps=5000"]).to_dict()
    assert restore(tmp_path, toy_state(), config=longer).step == 3


def test_load_params_errors_name_the_workdir(tmp_path):
    with pytest.raises(checkpoint.CheckpointError, match="holds no checkpoints"):
        workdir_lib.load_params(tmp_path)
    save_steps(tmp_path, [3])
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint '9'"):
        workdir_lib.load_params(tmp_path, "9")


def test_save_writes_a_temporary_directory_then_renames_it(tmp_path):
    import threading

    directory = workdir_lib.checkpoint_directory(tmp_path)
    seen, done = set(), threading.Event()

    def watch():
        while not done.is_set():
            if directory.is_dir():
                seen.update(p.name for p in directory.iterdir())
            time.sleep(0.001)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        save_steps(tmp_path, [4])
    finally:
        done.set()
        watcher.join()
    # While the save ran, only the temporary name (and, once renamed, the final one) existed.
    assert "4.orbax-checkpoint-tmp" in seen and seen <= {"4", "4.orbax-checkpoint-tmp"}
    assert [p.name for p in directory.iterdir()] == ["4"]
