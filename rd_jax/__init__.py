"""rd_jax: a JAX/Flax implementation of Robust Dancer (long-term 3D dance synthesis from unpaired data).

The Python API (rd_jax.api): `load_model`, `generate`, `save`, `evaluate`, `music_features`,
importable from here; the command line is `rd-jax` (or `python -m rd_jax`).

Importing rd_jax has one side effect: JAX's persistent compilation cache is pointed at the
user's cache folder (~/.cache/rd_jax/jax) unless RD_JAX_NO_COMPILATION_CACHE=1 or
JAX_COMPILATION_CACHE_DIR is set (rd_jax.compilation_cache says how); JAX is not imported.
"""
from rd_jax import compilation_cache as _compilation_cache

__version__ = "0.1.0"
# Loaded on first use, so that `import rd_jax.errors` or `rd-jax --help` does not import JAX.
_API = ("load_model", "generate", "save", "evaluate", "music_features", "Model", "Dances", "Music")
__all__ = list(_API)
_compilation_cache.enable()


def __getattr__(name):
    if name in _API:
        from rd_jax import api
        return getattr(api, name)
    raise AttributeError(f"module 'rd_jax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))
