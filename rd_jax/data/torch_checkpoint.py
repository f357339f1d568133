"""Reading a PyTorch state_dict without torch (the authors' released checkpoint, SPEC §2b).

`torch.save(model.state_dict(), path)` (torch >= 1.6) writes a zip archive:
  <name>/data.pkl   the pickled dict key -> tensor
  <name>/data/<id>  one raw storage per id, little-endian unless <name>/byteorder says "big"
A tensor is pickled as a call of torch._utils._rebuild_tensor_v2(storage, offset, size, stride,
...), its storage as a persistent id ("storage", dtype class such as torch.FloatStorage, id,
device, numel). data.pkl is read by rd_jax.data.safe_pickle with stand-ins for exactly these
names and collections.OrderedDict, so no other function can be called; each tensor becomes a
numpy array copied out of its storage with its offset and strides, so views (slices,
transposes, several tensors on one storage) come out as torch shows them.
The legacy format of torch < 1.6 (a sequence of pickles, not a zip) is refused with a message
saying so. An `.npz` with the same keys is read as well.
"""
from __future__ import annotations

import collections
import dataclasses
import pathlib
import pickle
import zipfile

import numpy as np

from rd_jax.data import safe_pickle
from rd_jax.errors import TorchCheckpointError, plural


# torch's typed storage classes -> numpy dtype; bfloat16 is widened to float32 on reading.
_STORAGE_DTYPES = {
    "FloatStorage": np.float32, "DoubleStorage": np.float64, "HalfStorage": np.float16,
    "BFloat16Storage": "bfloat16", "LongStorage": np.int64, "IntStorage": np.int32,
    "ShortStorage": np.int16, "CharStorage": np.int8, "ByteStorage": np.uint8, "BoolStorage": np.bool_,
}
# The first bytes of a legacy (torch < 1.6) file: a protocol-2 pickle of its magic number.
_LEGACY_MAGIC = b"\x80\x02\x8a\x0a\x6c\xfc\x9c\x46\xf9\x20\x6a\xa8\x50\x19"


@dataclasses.dataclass(frozen=True)
class _StorageType:
    """Stand-in for a torch storage class: names its element type, cannot be called."""
    name: str


@dataclasses.dataclass(frozen=True)
class _Storage:
    values: np.ndarray  # (numel,) in the storage's dtype


def _rebuild_tensor(storage, storage_offset, size, stride, requires_grad=False, backward_hooks=None,
                    metadata=None):
    """Stand-in for torch._utils._rebuild_tensor_v2: the view of `storage` torch would build."""
    if not isinstance(storage, _Storage):
        raise pickle.UnpicklingError(f"a tensor is rebuilt from {type(storage).__name__}, not a storage")
    size, stride = tuple(int(n) for n in size), tuple(int(s) for s in stride)
    offset = int(storage_offset)
    if len(size) != len(stride) or offset < 0 or min(size + stride, default=0) < 0:
        raise pickle.UnpicklingError(f"invalid tensor view: offset {offset}, size {size}, stride {stride}")
    values = storage.values
    if 0 in size:
        return np.zeros(size, values.dtype)
    last = offset + sum((n - 1) * s for n, s in zip(size, stride))
    if last >= len(values):
        raise pickle.UnpicklingError(f"a tensor view (offset {offset}, size {size}, stride {stride}) runs past "
                                     f"its storage of {plural(len(values), 'value')}")
    view = np.lib.stride_tricks.as_strided(values[offset:], size, tuple(s * values.itemsize for s in stride),
                                           writeable=False)
    return np.array(view)


def _rebuild_parameter(data, requires_grad=False, backward_hooks=None):
    """Stand-in for torch._utils._rebuild_parameter (a state_dict saved with keep_vars=True)."""
    return data


def _storage_reader(archive: zipfile.ZipFile, prefix: str, byteorder: str):
    """persistent_load for the archive's storages, each read (and checked for length) once."""
    cache = {}

    def load(pid):
        if not (isinstance(pid, tuple) and len(pid) == 5 and pid[0] == "storage"
                and isinstance(pid[1], _StorageType)):
            raise pickle.UnpicklingError(f"unsupported persistent id {pid!r:.80}")
        _, storage_type, key, _location, numel = pid
        if key not in cache:
            name = f"{prefix}/data/{key}"
            try:
                raw = archive.read(name)
            except KeyError:
                raise pickle.UnpicklingError(f"storage {name} is missing from the archive") from None
            dtype = _STORAGE_DTYPES[storage_type.name]
            widen = dtype == "bfloat16"
            dtype = np.dtype(np.uint16 if widen else dtype).newbyteorder("<" if byteorder == "little" else ">")
            if len(raw) < int(numel) * dtype.itemsize:
                raise pickle.UnpicklingError(f"storage {name} holds {plural(len(raw), 'byte')}, "
                                             f"{plural(int(numel), 'value')} of "
                                             f"{storage_type.name} need {int(numel) * dtype.itemsize}")
            values = np.frombuffer(raw, dtype, count=int(numel)).astype(dtype.newbyteorder("="))
            if widen:  # bfloat16 is the top half of a float32
                values = (values.astype(np.uint32) << 16).view(np.float32)
            cache[key] = _Storage(values)
        return cache[key]

    return load


_ALLOWED = {
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    **{("torch", name): _StorageType(name) for name in _STORAGE_DTYPES},
}


def _read_zip(path: pathlib.Path) -> dict:
    with zipfile.ZipFile(path) as archive:
        pickles = [name for name in archive.namelist() if name.endswith("/data.pkl") and name.count("/") == 1]
        if len(pickles) != 1:
            raise TorchCheckpointError(f"{path}: a zip, but not a torch checkpoint (no <name>/data.pkl)")
        prefix = pickles[0].split("/")[0]
        byteorder = "little"
        if f"{prefix}/byteorder" in archive.namelist():
            byteorder = archive.read(f"{prefix}/byteorder").decode("ascii", "replace").strip()
            if byteorder not in ("little", "big"):
                raise TorchCheckpointError(f"{path}: unknown byte order {byteorder!r}")
        return safe_pickle.restricted_loads(archive.read(pickles[0]), _ALLOWED,
                                            persistent_load=_storage_reader(archive, prefix, byteorder))


def _read_npz(path: pathlib.Path) -> dict:
    with np.load(path, allow_pickle=False) as stored:
        return {key: stored[key] for key in stored.files}


def read_state_dict(path) -> dict[str, np.ndarray]:
    """A torch state_dict file (zip format) or an `.npz` of the same keys -> {key: array}, in
    the file's key order. Raises TorchCheckpointError naming the file when it is missing,
    truncated, in torch's legacy format, calls anything but the tensor-rebuild functions, or
    does not hold a flat dict of tensors."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise TorchCheckpointError(f"{path}: checkpoint file not found")
    with open(path, "rb") as handle:
        head = handle.read(64)
    try:
        if head.startswith(b"PK"):
            state = _read_npz(path) if path.suffix == ".npz" else _read_zip(path)
        elif _LEGACY_MAGIC in head:
            raise TorchCheckpointError(
                f"{path}: a checkpoint in torch's legacy format (written by torch < 1.6 or with "
                "_use_new_zipfile_serialization=False); re-save it with a current torch: "
                "torch.save(torch.load(path), new_path)")
        else:
            raise TorchCheckpointError(f"{path}: not a torch checkpoint (zip) or .npz file")
    except TorchCheckpointError:
        raise
    except safe_pickle.RefusedGlobal as error:
        raise TorchCheckpointError(f"{path}: not a plain state_dict, the pickle would call other code "
                                   f"({error})") from None
    except zipfile.BadZipFile as error:
        raise TorchCheckpointError(f"{path}: truncated or damaged archive ({error})") from None
    except Exception as error:  # malformed pickles and zips raise many types
        raise TorchCheckpointError(f"{path}: unreadable checkpoint ({type(error).__name__}: {error})") from None
    if not isinstance(state, dict) or not all(isinstance(k, str) and isinstance(v, np.ndarray)
                                              for k, v in state.items()):
        raise TorchCheckpointError(f"{path}: not a state_dict (a flat dict of tensors); save "
                                   "model.state_dict() itself, not a dict around it")
    return dict(state)
