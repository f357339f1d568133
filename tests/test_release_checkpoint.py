"""Reading torch state_dicts without torch (rd_jax.data.torch_checkpoint): the release's real file
format, views and dtypes, the .npz twin, and every way a file can be bad.

Fixtures (tests/data/release_parity_small/README.md): the parity vectors' state_dict_small.pt as
torch.save wrote it, with the sha256 of every array of its .npz twin; torch_views.pt (views with
offsets and strides, several dtypes, a Parameter), torch_legacy.pt and torch_nested.pt, written
once with torch by experiments/make_release_fixtures.py.
"""
import hashlib
import json
import pathlib
import pickle
import zipfile

import numpy as np
import pytest

from rd_jax.data.torch_checkpoint import TorchCheckpointError, read_state_dict
from unsafe_pickle import Exploit

DATA = pathlib.Path(__file__).parent / "data" / "release_parity_small"


def array_sha256(array: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and C-order bytes (as experiments/make_release_fixtures.py)."""
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def test_release_file_reads_to_the_arrays_of_its_npz_twin():
    state = read_state_dict(DATA / "state_dict_small.pt")
    stored = json.loads((DATA / "state_dict_small.json").read_text())["arrays"]
    assert list(state) == list(stored)  # the file's key order, 298 keys
    for key, array in state.items():
        assert list(array.shape) == stored[key]["shape"] and array.dtype.str == stored[key]["dtype"], key
        assert array_sha256(array) == stored[key]["sha256"], key
    assert sum(a.size for a in state.values()) == 2_871_197  # the release's parameters, frozen included


def test_npz_with_the_same_keys_reads_the_same(tmp_path):
    state = read_state_dict(DATA / "state_dict_small.pt")
    np.savez(tmp_path / "state.npz", **state)
    again = read_state_dict(tmp_path / "state.npz")
    assert list(again) == list(state)
    for key in state:
        np.testing.assert_array_equal(again[key], state[key])


def test_views_dtypes_and_parameters_come_out_as_torch_shows_them():
    state = read_state_dict(DATA / "torch_views.pt")
    with np.load(DATA / "torch_views_expected.npz") as expected:
        assert sorted(state) == sorted(expected.files)
        for key in expected.files:
            assert state[key].dtype == expected[key].dtype, key
            np.testing.assert_array_equal(state[key], expected[key], err_msg=key)
    whole = np.arange(60, dtype=np.float32).reshape(6, 10)
    np.testing.assert_array_equal(state["transposed"], whole.T)        # strides (1, 10)
    np.testing.assert_array_equal(state["stepped"], whole[::2, ::3])   # strides (20, 3)
    np.testing.assert_array_equal(state["columns"], whole[:, 3:7])     # offset 3
    assert state["bfloat16"].dtype == np.float32  # widened exactly
    state["whole"][0, 0] = -1  # copies, not views of one buffer
    assert state["transposed"][0, 0] == 0


def _zip_checkpoint(path, pickled: bytes, storages=()):
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("archive/data.pkl", pickled)
        for key, data in storages:
            archive.writestr(f"archive/data/{key}", data)
    return path


def test_a_pickle_that_would_call_a_function_is_refused_before_running(tmp_path):
    marker = tmp_path / "pwned"
    path = _zip_checkpoint(tmp_path / "evil.pt", pickle.dumps({"weight": Exploit(marker)}, protocol=2))
    with pytest.raises(TorchCheckpointError, match=r"evil\.pt: not a plain state_dict, .*refusing to load global "
                                                   r"(posix|os)\.system"):
        read_state_dict(path)
    assert not marker.exists()


def test_storage_shorter_than_its_tensor_is_refused(tmp_path):
    path = tmp_path / "short.pt"
    with zipfile.ZipFile(DATA / "state_dict_small.pt") as source, zipfile.ZipFile(path, "w") as copy:
        for name in source.namelist():
            data = source.read(name)
            copy.writestr(name, data[:100] if name == "state_dict_small/data/0" else data)
    with pytest.raises(TorchCheckpointError, match="storage state_dict_small/data/0 holds 100 bytes, 2048 values"):
        read_state_dict(path)


@pytest.mark.parametrize("case, message", [
    ("missing", "checkpoint file not found"),
    ("text", "not a torch checkpoint"),
    ("truncated", "truncated or damaged archive"),
    ("legacy", "legacy format"),
    ("nested", "not a state_dict"),
    ("zip_without_pickle", "no <name>/data.pkl"),
])
def test_bad_files_give_one_clear_error_naming_the_file(tmp_path, case, message):
    path = tmp_path / "model.pt"
    if case == "text":
        path.write_text("hello\n")
    elif case == "truncated":
        path.write_bytes((DATA / "state_dict_small.pt").read_bytes()[:500_000])
    elif case == "legacy":
        path = DATA / "torch_legacy.pt"
    elif case == "nested":
        path = DATA / "torch_nested.pt"
    elif case == "zip_without_pickle":
        with zipfile.ZipFile(path, "w") as archive:
            archive.writestr("readme.txt", "no model here")
    with pytest.raises(TorchCheckpointError, match=message) as error:
        read_state_dict(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)
