"""Atomic file writing: a file under its final name is always complete.

Every writer in the project goes through `atomic_path` (for tools that write a path
themselves: ffmpeg, matplotlib) or `atomic_open` (for a file handle).
"""
from __future__ import annotations

import contextlib
import json
import pathlib
import secrets


@contextlib.contextmanager
def atomic_path(path, keep_suffix: bool = False):
    """Yield a temporary path next to `path`, moved onto `path` only if the block succeeds.

    On any error (or interruption) the temporary file is removed and `path` is untouched.
    Temporary names are `.<name>.<random>.tmp` (plus the final suffix with `keep_suffix`, for
    tools that infer the format from it), so a crashed run leaves only such files. The file is
    not created here, so whatever writes it gives it the usual permissions.
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix if keep_suffix else ''}")
    try:
        yield temporary
        temporary.replace(path)
    finally:
        temporary.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb"):
    """Yield an open temporary file that replaces `path` when the block succeeds (see atomic_path)."""
    with atomic_path(path) as temporary:
        with open(temporary, mode) as handle:
            yield handle


def atomic_write_json(path, obj, indent: int = 1) -> None:
    with atomic_open(path, "w") as handle:
        json.dump(obj, handle, indent=indent)
