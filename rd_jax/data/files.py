"""Atomic file writing: a file under its final name is always complete.

Every writer in the project goes through `atomic_path` (for tools that write a path
themselves: ffmpeg, matplotlib) or `atomic_open` (for a file handle); a directory written as
one piece (an imported model) through `atomic_directory`. A command writing into a folder
holds `output_folder_lock` on it, so two commands never write into one folder at once.
"""
from __future__ import annotations

import contextlib
import errno
import glob
import json
import os
import pathlib
import re
import secrets
import shutil

from rd_jax.errors import UserError


def _running(pid: int) -> bool:
    """Whether process `pid` exists (assumed so where that cannot be asked)."""
    if pid == os.getpid() or os.name != "posix":
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's
        return True
    return True


def _remove_stale_temporaries(path: pathlib.Path) -> None:
    """Delete the temporaries of `path` that a killed writer left (SIGKILL, power loss: no
    cleanup ran): `.<name>.<pid>-<hex>.tmp[<suffix>]` of a process that no longer exists, and
    the pid-less `.<name>.<hex>.tmp[<suffix>]` of earlier versions. A running writer's
    temporary and every other file are left alone."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.(?:(\d+)-)?[0-9a-f]{{8}}\.tmp(?:{re.escape(path.suffix)})?")
    for candidate in path.parent.glob(f".{glob.escape(path.name)}.*.tmp*"):
        match = pattern.fullmatch(candidate.name)
        if match and candidate.is_file() and not (match.group(1) and _running(int(match.group(1)))):
            candidate.unlink(missing_ok=True)


def check_output_file(path) -> pathlib.Path:
    """UserError when `path` cannot be written as a file: it is a directory, or a folder above it
    is a file (checked, not created, here; commands call it before their work, and every
    atomic write does)."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise UserError(f"{path}: is a directory; give a file name")
    existing = next(parent for parent in path.parents if parent.exists())
    if not existing.is_dir():
        raise UserError(f"{path}: {existing} is not a directory")
    return path


@contextlib.contextmanager
def atomic_path(path, keep_suffix: bool = False):
    """Yield a temporary path next to `path`, moved onto `path` only if the block succeeds.

    On any error (or interruption) the temporary file is removed and `path` is untouched.
    Temporary names are `.<name>.<pid>-<random>.tmp` (plus the final suffix with
    `keep_suffix`, for tools that infer the format from it), so a killed run leaves only such
    files, and the next write of `path` removes those of writers that are gone. The file is
    not created here, so whatever writes it gives it the usual permissions. UserError (before
    the block runs) when `path` cannot be a file (check_output_file).
    """
    path = check_output_file(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    temporary = path.with_name(
        f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix if keep_suffix else ''}")
    try:
        yield temporary
        temporary.replace(path)
    except OSError as error:  # the system refused the temporary: name the file the user asked for
        if error.filename is None or pathlib.Path(error.filename) != temporary:
            raise
        raise UserError(f"{path}: cannot be written ({error.strerror or error})") from None
    finally:
        temporary.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb"):
    """Yield an open temporary file that replaces `path` when the block succeeds (see atomic_path)."""
    with atomic_path(path) as temporary:
        with open(temporary, mode) as handle:
            yield handle


def atomic_write_text(path, text: str) -> None:
    with atomic_open(path, "w") as handle:
        handle.write(text)


def atomic_write_json(path, obj, indent: int = 1) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent))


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


LOCK_NAME = ".rd_jax.lock"


def _remove_created(created) -> None:
    """rmdir the folders of `created` (innermost first) that are still empty."""
    for folder in created:
        with contextlib.suppress(OSError):
            folder.rmdir()


def check_output_folder(folder, flag: str) -> pathlib.Path:
    """UserError (naming `flag`) unless files can be written into folder `folder`: it, or a
    folder above it, is a file, or a folder cannot be made or written there. Tried for real (a
    folder made and a file written, both removed again), as permissions do not tell (root, or
    /proc, read-only mounts); nothing is left behind."""
    folder = pathlib.Path(folder)
    existing = next((parent for parent in (folder, *folder.parents) if parent.exists()), None)
    if existing is not None and not existing.is_dir():
        raise UserError(f"{flag} {folder}: {existing} is not a directory")
    created = [parent for parent in (folder, *folder.parents) if not parent.exists()]
    probe = folder / f".rd_jax-probe.{os.getpid()}-{secrets.token_hex(4)}.tmp"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.touch()
    except OSError as error:
        raise UserError(f"{flag} {folder}: cannot write there ({error.strerror or error})") from None
    finally:
        probe.unlink(missing_ok=True)
        _remove_created(created)
    return folder


@contextlib.contextmanager
def output_folder_lock(folder, flag: str = "--out"):
    """Hold an exclusive lock on output folder `folder` for the block (fcntl, on the file
    `<folder>/.rd_jax.lock`, which names the holder's pid and is removed after).

    The folder is made here if need be (a place where no folder can be made or written is a
    UserError now, before any work), and removed again after the block with any folders made
    for it if nothing was written into them. UserError when another process holds the lock:
    two commands writing the same files would each report their own dance while the last one
    silently won.
    """
    import fcntl

    folder = check_output_folder(folder, flag)
    created = [parent for parent in (folder, *folder.parents) if not parent.exists()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
        handle = open(folder / LOCK_NAME, "a+")
    except OSError as error:
        _remove_created(created)
        raise UserError(f"{flag} {folder}: cannot write there ({error.strerror or error})") from None
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as error:
            if error.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise UserError(f"{flag} {folder}: cannot lock it ({error.strerror or error})") from None
            handle.seek(0)
            holder = handle.read().strip()
            raise UserError(f"{flag} {folder}: another command is writing into this folder"
                            f"{f' (process {holder})' if holder.isdigit() else ''}; wait for it to finish "
                            "or choose another --out") from None
        handle.seek(0)
        handle.truncate()
        handle.write(str(os.getpid()))
        handle.flush()
        try:
            yield folder
        finally:
            (folder / LOCK_NAME).unlink(missing_ok=True)  # while still held: no one else has it
    finally:
        handle.close()
        _remove_created(created)
