"""Worst parity errors of the `released` preset against the authors' PyTorch vectors, per tensor.

usage: python experiments/release_parity_report.py

Runs the comparisons of tests/test_release_parity.py (same fixtures, same model calls) with
each assertion replaced by a record of |ours − theirs| / max(1, max|theirs|), and prints them
worst first; the tests require every one to be at most 1e-4.
"""
from __future__ import annotations

import json
import pathlib
import sys
import tempfile

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import test_release_parity as parity  # noqa: E402
from rd_jax import released  # noqa: E402
from rd_jax.release_import import import_release  # noqa: E402


def main():
    worst = {}

    def record(ours, theirs, name):
        ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
        error = float(np.abs(ours - theirs).max() / max(1.0, np.abs(theirs).max()))
        worst[name] = max(worst.get(name, 0.0), error)

    parity.assert_close = record
    with tempfile.TemporaryDirectory() as folder:
        dims = json.loads((parity.DATA / "state_dict_small.json").read_text())["dims"]
        import_release(parity.DATA / "state_dict_small.pt", pathlib.Path(folder) / "small", dims=dims)
        imported = released.load_released(pathlib.Path(folder) / "small")
    forward = dict(np.load(parity.DATA / "forward_small.npz"))
    generation = dict(np.load(parity.DATA / "generate_small.npz"))
    captured = parity.captured.__wrapped__(imported, forward)
    parity.test_prediction_and_every_loss(imported, forward)
    parity.test_long_history_intermediates(captured, forward)
    parity.test_style_intermediates(captured, forward)
    parity.test_generator_intermediates(captured, forward)
    parity.test_generate_old(imported, generation)
    for step in (0, 9, 19):
        parity.test_generate_old_steps(imported, generation, step)
    print("worst |ours - theirs| / max(1, max|theirs|), float32 on", sys.platform)
    for name, error in sorted(worst.items(), key=lambda item: -item[1]):
        print(f"{error:9.2e}  {name}")


if __name__ == "__main__":
    main()
