"""Copy the unpaired SynthDance run's final checkpoint into rd_jax/assets/bundled_model/, the
project's bundled model: parameters, config and style seeds, without optimiser state.

    .venv/bin/python experiments/synthdance/bundle_model.py [--run runs/synthdance/train/unpaired]

The bundle is a training workdir as `generate` and rd_jax.training.checkpoint's
load_checkpoint_for_inference read it (config.json, style_seeds.npz, checkpoints/<step>/ with
the `params` and `config` items), with the run's data_measures.json or else the bundle's. It is
written under a temporary name, checked by loading it back with that loader (same step,
identical parameters), then moved into place; it must stay under 20 MB.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

import jax
import numpy as np
import orbax.checkpoint as ocp

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from rd_jax import workdir as workdir_lib  # noqa: E402
from rd_jax.data import seeds  # noqa: E402
from rd_jax.evaluation.long_dance import DATA_MEASURES_FILE  # noqa: E402

BUNDLE = REPO / "rd_jax" / "assets" / "bundled_model"
MAX_BYTES = 20 * 1024 * 1024


def directory_bytes(path: pathlib.Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def same_params(a, b) -> bool:
    a, b = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))


def holds(run: pathlib.Path, out: pathlib.Path = BUNDLE) -> bool:
    """True if `out` is already the bundle of `run`'s final checkpoint: the same step, identical
    parameters (a bundle of an earlier training of the same config has the same step) and the
    run's latest rollout defaults (they may change without a new training)."""
    if not (out / "checkpoints").is_dir():
        return False
    run_config = json.loads((pathlib.Path(run) / "config.json").read_text())
    step = run_config["steps"]
    bundled = workdir_lib.load_checkpoint_for_inference(out, "latest")
    return (bundled.step == step and bundled.config.get("rollout") == run_config.get("rollout")
            and same_params(bundled.params, workdir_lib.load_params(run, str(step))[0]))


def bundle(run: pathlib.Path, out: pathlib.Path = BUNDLE) -> pathlib.Path:
    """Write the bundle of `run`'s final checkpoint (its config's `steps`) to `out`."""
    run = pathlib.Path(run)
    run_config = json.loads((run / "config.json").read_text())
    step = run_config["steps"]
    params, saved_config, step = workdir_lib.load_params(run, str(step))
    if "rollout" in run_config:  # resumable: the run's latest rollout defaults, as generation reads them
        saved_config = {**saved_config, "rollout": run_config["rollout"]}
    temporary = out.with_name(out.name + ".tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir(parents=True)
    (temporary / "config.json").write_text(json.dumps(saved_config, indent=2) + "\n")
    shutil.copy(run / seeds.STYLE_SEEDS_FILE, temporary / seeds.STYLE_SEEDS_FILE)
    # the style data numbers long_dance.py prints beside a dance: the run's, else the bundle's own
    # (they are the training data's, which a new training on the same world keeps)
    for measures in (run / DATA_MEASURES_FILE, out / DATA_MEASURES_FILE):
        if measures.is_file():
            shutil.copy(measures, temporary / DATA_MEASURES_FILE)
            break
    manager = workdir_lib.open_manager(temporary, keep=1)
    manager.save(step, args=ocp.args.Composite(params=ocp.args.StandardSave(params),
                                               config=ocp.args.JsonSave(saved_config)))
    manager.wait_until_finished()
    manager.close()

    loaded = workdir_lib.load_checkpoint_for_inference(temporary, "latest")
    if loaded.step != step or not same_params(params, loaded.params):
        raise RuntimeError(f"the bundle in {temporary} does not load back as step {step} of {run}")
    size = directory_bytes(temporary)
    if size > MAX_BYTES:
        raise RuntimeError(f"the bundle of {run} is {size / 2**20:.1f} MB, over the 20 MB limit")
    shutil.rmtree(out, ignore_errors=True)
    temporary.rename(out)
    print(f"bundled step {step} of {run} into {out} ({size / 2**20:.2f} MB)")
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=pathlib.Path, default=REPO / "runs" / "synthdance" / "train" / "unpaired",
                        help="the unpaired run's training workdir")
    parser.add_argument("--out", type=pathlib.Path, default=BUNDLE)
    args = parser.parse_args(argv)
    bundle(args.run, args.out)


if __name__ == "__main__":
    main()
