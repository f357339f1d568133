"""Atomic file writing: a file under its final name is always complete.

Every writer in the project goes through `atomic_path` (for tools that write a path
themselves: ffmpeg, matplotlib) or `atomic_open` (for a file handle); a directory written as
one piece (an imported model) through `atomic_directory`.
"""
from __future__ import annotations

import contextlib
import json
import pathlib
import secrets
import shutil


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


@contextlib.contextmanager
def atomic_directory(path):
    """Yield a temporary directory next to `path`, renamed to `path` only if the block succeeds.

    On any error (or interruption) the temporary directory is removed, with any parent
    directories made for it, so `path` either does not exist or is complete. `path` may exist
    only as an empty directory (FileExistsError otherwise, before anything is written).
    """
    path = pathlib.Path(path).absolute()
    if path.exists() and not (path.is_dir() and not any(path.iterdir())):
        raise FileExistsError(f"{path} already exists")
    created = [parent for parent in path.parents if not parent.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    temporary.mkdir()
    done = False
    try:
        yield temporary
        temporary.replace(path)
        done = True
    finally:
        shutil.rmtree(temporary, ignore_errors=True)
        for parent in created if not done else ():  # innermost first; only the ones made here
            with contextlib.suppress(OSError):
                parent.rmdir()
