"""Shared pytest fixtures: a synthetic AIST++ tree (see tests/aist_fixture.py) and its cache."""
import atexit
import os
import shutil
import signal
import tempfile

# One persistent XLA compilation cache for the whole session, inherited by subprocesses:
# the tiny train step and rollout are compiled by many tests (and CLI subprocesses) with the
# same shapes, and compiling dominates the suite's time on 2 cores. Set before jax is imported.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _cache_dir = tempfile.mkdtemp(prefix="rd_jax_xla_cache_")
    atexit.register(shutil.rmtree, _cache_dir, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache_dir
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

# LLVM's optimisation passes are most of each compilation, and the suite compiles far more than it
# runs: at level 0 the same programs compile in about half the time (what is computed is the same;
# float rounding may differ, as between CPUs). Inherited by subprocesses; a given XLA_FLAGS wins.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

# A suite started in the background (`cmd &`, nohup) inherits SIGINT ignored, and so would the
# commands the interrupt tests start (an ignored signal stays ignored across exec, and Python then
# raises no KeyboardInterrupt): Python's own handler here is reset to the default in each child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

import pytest  # noqa: E402

from aist_fixture import build_aist_fixture  # noqa: E402
from rd_jax.data import music  # noqa: E402

# librosa's numba kernels, loaded under rd_jax's lock before any test uses librosa directly:
# pytest-xdist's workers start together, and on a fresh install they would otherwise compile the
# same kernels into numba's cache at once and corrupt it
music.import_librosa()


@pytest.fixture(scope="session")
def aist_tree(tmp_path_factory):
    """An AistFixture (aist_dir, music_dir, splits, ...) written once per test session."""
    return build_aist_fixture(tmp_path_factory.mktemp("aist_fixture"))


@pytest.fixture(scope="session")
def aist_cache(aist_tree, tmp_path_factory):
    """Path of the preprocessed cache of `aist_tree` (load it with rd_jax.data.cache.load_cache)."""
    from rd_jax.data.preprocess import preprocess

    out = tmp_path_factory.mktemp("aist_cache")
    preprocess(aist_tree.aist_dir, aist_tree.music_dir, out, workers=1, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_checkpoint(aist_cache, tmp_path_factory):
    """Workdir of a 20-step run of the `tiny` preset on `aist_cache` (checkpoint, config.json,
    style_seeds.npz), for the generation tests."""
    from rd_jax.data.cache import load_cache
    from rd_jax.training import config, train

    workdir = tmp_path_factory.mktemp("tiny_run")
    run_config = config.apply_overrides(config.get_preset("tiny"), ["steps=20", "log_every=10", "eval_every=20",
                                                                    "checkpoint_every=20", "learning_rate=1e-3"])
    train.train_and_evaluate(run_config, workdir, load_cache(aist_cache))
    return workdir


@pytest.fixture(scope="session")
def golden():
    """The upstream reference values (tests/data/GOLDEN_README.md): every array of
    golden_metrics.npz, plus its JSON (FID/Dist) under "json"."""
    import json
    import pathlib

    import numpy as np

    data_dir = pathlib.Path(__file__).parent / "data"
    with np.load(data_dir / "golden_metrics.npz") as data:
        arrays = {key: data[key] for key in data.files}
    arrays["json"] = json.loads((data_dir / "golden_metrics.json").read_text())
    return arrays
