"""Atomic writes: complete files only, plain-open permissions, nothing left on failure, and
what a killed writer left removed by the next write."""
import os
import re
import stat
import subprocess
import sys

import pytest

from rd_jax.data.files import atomic_open, atomic_path
from rd_jax.errors import UserError


def test_atomic_file_gets_plain_open_permissions(tmp_path):
    with atomic_open(tmp_path / "a.bin") as handle:
        handle.write(b"abc")
    with open(tmp_path / "b.bin", "wb") as handle:
        handle.write(b"abc")
    mode = stat.S_IMODE(os.stat(tmp_path / "a.bin").st_mode)
    assert mode == stat.S_IMODE(os.stat(tmp_path / "b.bin").st_mode)
    assert (tmp_path / "a.bin").read_bytes() == b"abc"


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as handle:
            handle.write(b"new, half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def dead_pid():
    """A process id that no longer exists: a finished child's."""
    child = subprocess.Popen([sys.executable, "-c", ""])
    child.wait()
    return child.pid


def test_next_write_removes_the_stale_temporaries_of_its_own_name_only(tmp_path):
    """What a SIGKILL during a write leaves is removed by the next write of that path; the
    temporaries of other names, of running writers, and other files stay."""
    stale = [".dance.mp4.0123abcd.tmp.mp4",                 # pid-less: written before pids were in the name
             f".dance.mp4.{dead_pid()}-89abcdef.tmp.mp4",
             f".dance.mp4.{dead_pid()}-00ff00ff.tmp"]
    kept = [f".dance.mp4.{os.getpid()}-0123abcd.tmp.mp4",   # a running writer's
            ".other.mp4.0123abcd.tmp.mp4", ".dance.npy.0123abcd.tmp", ".dance.mp4.notes",
            ".dance.mp4.0123abcz.tmp.mp4", "dance.mp4.0123abcd.tmp.mp4", ".xdance.mp4.0123abcd.tmp.mp4"]
    for name in stale + kept:
        (tmp_path / name).write_bytes(b"partial")
    with atomic_path(tmp_path / "dance.mp4", keep_suffix=True) as temporary:
        assert temporary.name.startswith(f".dance.mp4.{os.getpid()}-") and temporary.name.endswith(".tmp.mp4")
        temporary.write_bytes(b"complete")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(kept + ["dance.mp4"])
    assert (tmp_path / "dance.mp4").read_bytes() == b"complete"


def test_a_directory_or_a_path_under_a_file_is_a_user_error_before_the_write(tmp_path):
    """Every writer goes through atomic_path: none gets as far as os.replace onto a directory."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "a_file").write_text("x")
    for path, message in ((tmp_path / "folder", "folder: is a directory; give a file name"),
                          (tmp_path / "a_file" / "out.json", f"out.json: {tmp_path / 'a_file'} is not a directory")):
        with pytest.raises(UserError, match=re.escape(message)):
            with atomic_open(path) as handle:
                handle.write(b"never")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "folder"]
    assert list((tmp_path / "folder").iterdir()) == []
