"""Shared pytest fixtures: a synthetic AIST++ tree (see tests/aist_fixture.py) and its cache."""
import pytest

from aist_fixture import build_aist_fixture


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
