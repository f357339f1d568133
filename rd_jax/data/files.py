"""Atomic file writing: a file under its final name is always complete."""
from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb"):
    """Yield a temporary file next to `path` that replaces `path` when the block succeeds.

    On any error (or interruption) the temporary file is removed and `path` is untouched.
    Temporary names are `.<name>.<random>.tmp`, so a crashed run leaves only such files.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
        # mkstemp creates 0600 files; give the result the permissions of a plain open().
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
