"""JAX's persistent compilation cache, on by default in the user's cache folder.

Compiling the rollout and the training step takes most of a cold demo (tens of seconds on
2 cores); with the cache a second process loads the compiled programs instead. `import
rd_jax` calls `enable()`, whose only effect is to name the folder to JAX (an environment
variable if JAX is not imported yet, else JAX's config); it imports nothing and creates
nothing: JAX creates the folder when it first writes a program there.

- The folder: $JAX_COMPILATION_CACHE_DIR when set (or a folder already set in JAX's config),
  else $XDG_CACHE_HOME/rd_jax/jax, else ~/.cache/rd_jax/jax.
- RD_JAX_NO_COMPILATION_CACHE=1 turns it off (JAX then compiles in every process).
- JAX's other settings stand: programs that compile in under a second are not stored
  (JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS), and the folder is not size-limited (delete it
  to reclaim the space; JAX_COMPILATION_CACHE_MAX_SIZE needs the `filelock` package).
- A cache is trusted code: keep it in a folder only you can write (JAX's warning).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

DISABLE = "RD_JAX_NO_COMPILATION_CACHE"
JAX_VARIABLE = "JAX_COMPILATION_CACHE_DIR"


def default_directory() -> Path:
    """$XDG_CACHE_HOME/rd_jax/jax, else ~/.cache/rd_jax/jax."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rd_jax" / "jax"


def disabled() -> bool:
    return os.environ.get(DISABLE, "").strip().lower() not in ("", "0", "false", "no")


def enable() -> str | None:
    """Point JAX's persistent compilation cache at default_directory() unless it is turned
    off or a folder is already chosen; returns the folder in use (None: no cache)."""
    if disabled():
        return None
    if os.environ.get(JAX_VARIABLE):
        return os.environ[JAX_VARIABLE]  # JAX reads it itself
    jax = sys.modules.get("jax")
    if jax is not None and jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    try:
        directory = str(default_directory())
    except RuntimeError:  # no home folder to be found
        return None
    if jax is None:
        os.environ[JAX_VARIABLE] = directory  # read when JAX is imported (also by child processes)
    else:
        jax.config.update("jax_compilation_cache_dir", directory)
    return directory
