"""Shared pytest fixtures: a synthetic AIST++ tree (see tests/aist_fixture.py)."""
import pytest

from aist_fixture import build_aist_fixture


@pytest.fixture(scope="session")
def aist_tree(tmp_path_factory):
    """An AistFixture (aist_dir, music_dir, splits, ...) written once per test session."""
    return build_aist_fixture(tmp_path_factory.mktemp("aist_fixture"))
