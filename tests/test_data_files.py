"""Atomic writes: complete files only, plain-open permissions, nothing left on failure."""
import os
import stat

import pytest

from rd_jax.data.files import atomic_open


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
