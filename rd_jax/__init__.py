"""rd_jax: a JAX/Flax implementation of Robust Dancer (long-term 3D dance synthesis from unpaired data).

The Python API (rd_jax.api): `load_model`, `compile_generate`, `generate`, `save`, `evaluate`,
`music_features`, importable from here; the command line is `rd-jax` (or `python -m rd_jax`).

Importing rd_jax has one side effect: JAX's persistent compilation cache is pointed at the
user's cache folder (~/.cache/rd_jax/jax) unless RD_JAX_NO_COMPILATION_CACHE=1 or
JAX_COMPILATION_CACHE_DIR is set (rd_jax.compilation_cache says how); JAX is not imported.
"""
from rd_jax import compilation_cache as _compilation_cache

import sys as _sys

__version__ = "0.1.0"


def _quit_quietly_on_signals():
    """For `python -m rd_jax` until rd_jax.cli.main takes the signals over: Ctrl-C (unless
    ignored by whoever started us) or SIGTERM while Python still imports the command (before
    any file is written) prints main's one line (`interrupted`, `terminated`) and exits with
    its status (130, 143) at once, instead of a KeyboardInterrupt traceback through importlib.
    (_signal, not signal: that one imports enum, a good part of the time to cover.)"""
    import _signal
    import os

    def quit_now(signum, frame):
        os.write(2, b"interrupted\n" if signum == _signal.SIGINT else b"terminated\n")
        os._exit(128 + signum)

    if _signal.getsignal(_signal.SIGINT) is not _signal.SIG_IGN:
        _signal.signal(_signal.SIGINT, quit_now)
    _signal.signal(_signal.SIGTERM, quit_now)


if _sys.argv[:1] == ["-m"]:  # `python -m rd_jax` is starting (Python sets argv[0] so meanwhile)
    _quit_quietly_on_signals()
# Loaded on first use, so that `import rd_jax.errors` or `rd-jax --help` does not import JAX.
_API = ("load_model", "compile_generate", "generate", "save", "generate_and_save", "evaluate", "music_features", "Model", "Dances", "Music")
__all__ = list(_API)
_compilation_cache.enable()


def __getattr__(name):
    if name in _API:
        from rd_jax import api
        return getattr(api, name)
    raise AttributeError(f"module 'rd_jax' has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_API))
