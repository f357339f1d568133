"""Unpickling that can build only what the caller allows.

A pickle names the functions and classes it calls to rebuild its objects; a crafted one can
name `os.system`. `restricted_loads` resolves only the (module, name) pairs it is given, each
either to the real object or to a stand-in the caller supplies (how a torch checkpoint is read
without torch), and refuses every other name before anything is called. Used for AIST++ motion
pickles (rd_jax.data.aist) and torch checkpoints (rd_jax.data.torch_checkpoint).
"""
from __future__ import annotations

import io
import pickle
from typing import Any, Callable, Mapping


class RefusedGlobal(pickle.UnpicklingError):
    """The pickle names a global that is not allowed."""


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, file, allowed: Mapping[tuple[str, str], Any], persistent_load: Callable | None, **kwargs):
        super().__init__(file, **kwargs)
        self._allowed = allowed
        self._persistent_load = persistent_load

    def find_class(self, module, name):
        if (module, name) not in self._allowed:
            raise RefusedGlobal(f"refusing to load global {module}.{name}")
        stand_in = self._allowed[(module, name)]
        return super().find_class(module, name) if stand_in is None else stand_in

    def persistent_load(self, pid):
        if self._persistent_load is None:
            raise pickle.UnpicklingError("the pickle refers to external data (persistent ids)")
        return self._persistent_load(pid)


def restricted_loads(data: bytes, allowed: Mapping[tuple[str, str], Any], *,
                     persistent_load: Callable | None = None, encoding: str = "ASCII"):
    """Unpickle `data`, resolving a global (module, name) only when it is a key of `allowed`:
    to the real object where its value is None, else to that value. `persistent_load(pid)`
    resolves persistent ids (external storage). Raises RefusedGlobal for any other global, and
    whatever pickle raises for malformed data."""
    return _RestrictedUnpickler(io.BytesIO(data), allowed, persistent_load, encoding=encoding).load()
