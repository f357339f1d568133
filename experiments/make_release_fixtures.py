"""Write tests/data/release_parity_small/ from the release's parity vectors (and, with --torch,
the small torch-format fixtures that need torch to be written).

usage: python experiments/make_release_fixtures.py PARITY_DIR [--torch]

PARITY_DIR holds the parity vectors of the authors' released model (state_dict_small.pt/.npz/
.json, inputs_outputs_small.npz, generate_small.npz; see their README). Copied: the .pt as is;
of the .npz twin only a sha256 per array (the test reads the .pt and checks every array against
them); of the forward and generate vectors only the arrays the tests compare. --torch (run
with a Python that has torch, e.g. a throwaway venv: rd_jax never imports it) also writes
torch_views.pt / torch_views_expected.npz (views with offsets and strides, several dtypes, a
Parameter) and torch_legacy.pt (torch's pre-1.6 format).
"""
from __future__ import annotations

import argparse
import collections
import hashlib
import json
import pathlib
import re
import shutil

import numpy as np

OUT = pathlib.Path(__file__).resolve().parents[1] / "tests" / "data" / "release_parity_small"
FORWARD_KEPT = re.compile(
    r"in\..*|out\..*|run\.(return|hist|music)|hook\.(softmax\.(in0|out)|conv[KQ]\.out|src_emb\.out\.call2"
    r"|music_encoder\.layer_stack\.\d+\.out\.call0|music_linear\.out\.call\d"
    r"|style_stack\.\d+\.out|beat_stack\.\d+\.out|layer_stack\.\d+\.out|mag\.out|pose_decode\.out)"
    r"|derived\.(motion_style|H_condition|mag_alpha|mag_h_m)")
GENERATE_STEPS_IN_FULL = (0, 9, 19)


def array_sha256(array: np.ndarray) -> str:
    """sha256 of an array's dtype, shape and C-order bytes."""
    digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
    digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def copy_parity(parity: pathlib.Path):
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(parity / "state_dict_small.pt", OUT / "state_dict_small.pt")
    with np.load(parity / "state_dict_small.npz") as state:
        hashes = {key: {"shape": list(state[key].shape), "dtype": state[key].dtype.str,
                        "sha256": array_sha256(state[key])} for key in state.files}
    meta = json.loads((parity / "state_dict_small.json").read_text())
    (OUT / "state_dict_small.json").write_text(json.dumps(
        {"dims": meta["dims"], "params_trainable": meta["dims"]["params_trainable"], "arrays": hashes}, indent=1))
    with np.load(parity / "inputs_outputs_small.npz") as io:
        np.savez(OUT / "forward_small.npz", **{k: io[k] for k in io.files if FORWARD_KEPT.fullmatch(k)})
    with np.load(parity / "generate_small.npz") as gen:
        kept = {k: gen[k] for k in gen.files if k.startswith("gen.") or re.fullmatch(r"step\d+\.run\.return", k)
                or any(k.startswith(f"step{i:02d}.") and not k.endswith(("run.x", "run.beat"))
                       for i in GENERATE_STEPS_IN_FULL)}
        np.savez(OUT / "generate_small.npz", **kept)


def write_torch_fixtures():
    import torch

    base = torch.arange(60, dtype=torch.float32).reshape(6, 10)
    state = collections.OrderedDict(
        transposed=base.t(), rows=base[2:4], columns=base[:, 3:7], stepped=base[::2, ::3], whole=base,
        float64=torch.linspace(0, 1, 5, dtype=torch.float64), float16=torch.tensor([1.5, -2.25], dtype=torch.float16),
        bfloat16=torch.tensor([1.5, -2.25, 3.0e38], dtype=torch.bfloat16), int64=torch.arange(4),
        bool=torch.tensor([True, False]), scalar=torch.tensor(3.5), empty=torch.zeros(0, 3),
        parameter=torch.nn.Parameter(torch.ones(2)))
    torch.save(state, OUT / "torch_views.pt")
    expected = {k: (v.detach().float() if v.dtype == torch.bfloat16 else v.detach()).numpy() for k, v in state.items()}
    np.savez(OUT / "torch_views_expected.npz", **expected)
    torch.save(collections.OrderedDict(weight=torch.ones(2, 3)), OUT / "torch_legacy.pt",
               _use_new_zipfile_serialization=False)
    torch.save({"model": collections.OrderedDict(weight=torch.ones(2))}, OUT / "torch_nested.pt")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parity", type=pathlib.Path)
    parser.add_argument("--torch", action="store_true")
    args = parser.parse_args()
    copy_parity(args.parity)
    if args.torch:
        write_torch_fixtures()
    for path in sorted(OUT.iterdir()):
        print(f"{path.stat().st_size / 2**20:7.2f} MiB  {path.name}")


if __name__ == "__main__":
    main()
