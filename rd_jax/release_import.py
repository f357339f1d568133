"""The authors' released checkpoint (SPEC §2b) as an rd_jax workdir, without torch (the
`import-release CKPT --out WORKDIR [--dims DIMS.json] [--seeds-from CACHE]` command).

CKPT is their `torch.save(model.state_dict())` file (zip format, read by
rd_jax.data.torch_checkpoint) or an `.npz` of the same keys. DIMS gives the dimensions shapes
cannot tell (heads, head width; rd_jax.model.release_layout.ReleaseDims.from_json); without it
the release's defaults. Every key the model uses must be there with the shape the dims imply;
keys the model does not know are listed and ignored. Their inference loads the file with
`strict=False`, which would keep a missing module at its random initialisation without a word,
so a missing key stops the import here instead; only keys that cannot reach any output (the
beat table and the overwritten beat_stack layers) may be absent, and are then zero.

The workdir is an ordinary one (`generate`, `demo --model`, `train --init-from`):
  config.json       the `released` training preset with the checkpoint's model dimensions
  checkpoints/0/    orbax: parameters and config
  release.json      where it came from: file, sha256, dims, counts, unexpected and absent keys
  style_seeds.npz   with --seeds-from: per-genre seeds from a preprocessed cache, each its own
                    motion exemplar (the release's convention); without it `generate` needs
                    --seed-motion
It is written into a temporary directory and renamed at the end: a failed import leaves nothing.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib

import jax
import numpy as np

from rd_jax import workdir as workdir_lib
from rd_jax.data import files, seeds
from rd_jax.data.torch_checkpoint import read_state_dict
from rd_jax.errors import UserError, plural
from rd_jax.model import RobustDancer
from rd_jax.model import release_layout as layout
from rd_jax.model.robust_dancer import init_params
from rd_jax.training.config import get_preset


@dataclasses.dataclass(frozen=True)
class ImportReport:
    workdir: pathlib.Path
    trainable_parameters: int      # values in the model's parameters (= the release's trainable ones)
    frozen_values_checked: int     # values of the sinusoid tables compared with the computed ones
    unexpected_keys: tuple         # in the file, unknown to the model (ignored)
    absent_unused_keys: tuple      # not in the file, never reaching an output (set to zero)
    seed_genres: tuple             # genres of the stored style seeds (empty without --seeds-from)


def _listing(keys, limit: int = 6) -> str:
    keys = list(keys)
    return ", ".join(keys[:limit]) + (f" and {len(keys) - limit} more" if len(keys) > limit else "")


def _read_dims(dims) -> layout.ReleaseDims:
    """None (the release's defaults), a dict, or a path to a JSON file -> ReleaseDims."""
    if dims is None:
        return layout.ReleaseDims()
    if isinstance(dims, layout.ReleaseDims):
        return dims
    if not isinstance(dims, dict):
        path = pathlib.Path(dims)
        try:
            dims = json.loads(path.read_text())
        except OSError as error:
            raise UserError(f"{path}: cannot read dims ({error.strerror or error})") from None
        except json.JSONDecodeError as error:
            raise UserError(f"{path}: dims are not valid JSON ({error})") from None
    try:
        return layout.ReleaseDims.from_json(dims)
    except layout.ReleaseLayoutError as error:
        raise UserError(str(error)) from None


def checked_state_dict(state: dict, dims: layout.ReleaseDims, source) -> tuple[dict, tuple, tuple, int]:
    """Check a state_dict against `dims` -> (complete float32 state, unexpected keys, absent
    unused keys, frozen values checked); UserError naming the keys at fault."""
    expected = layout.expected_shapes(dims)
    unused = set(layout.unused_keys(dims))
    try:
        layout.check_layer_counts(dims, state)
    except layout.ReleaseLayoutError as error:
        raise UserError(f"{source}: {error}; pass --dims with the checkpoint's dimensions") from None
    missing = [k for k in expected if k not in state and k not in unused and k not in layout.FROZEN_KEYS]
    if missing:
        raise UserError(f"{source}: missing {plural(len(missing), 'key')} the model needs: {_listing(missing)}")
    wrong = [f"{k} {tuple(state[k].shape)}, dims imply {expected[k]}" for k in expected
             if k in state and tuple(state[k].shape) != expected[k]]
    if wrong:
        raise UserError(f"{source}: the dims imply other shapes for {plural(len(wrong), 'key')} "
                        f"({_listing(wrong, 3)}); pass --dims with the checkpoint's dimensions")
    not_float = [k for k in expected if k in state and not np.issubdtype(state[k].dtype, np.floating)]
    if not_float:
        raise UserError(f"{source}: {_listing(not_float)} hold {state[not_float[0]].dtype}, not floating point")
    complete = {k: np.asarray(state[k], np.float32) if k in state else np.zeros(shape, np.float32)
                for k, shape in expected.items()}
    not_finite = [k for k in expected if k in state and not np.isfinite(complete[k]).all()]
    if not_finite:
        raise UserError(f"{source}: NaN or infinite values in {_listing(not_finite)}")
    frozen = 0
    for key, rows in zip(layout.FROZEN_KEYS, (layout.POSITION_ROWS_USED, layout.MUSIC_POSITION_ROWS_USED)):
        if key in state:
            try:
                layout.check_frozen_table(key, complete[key], rows)
            except layout.ReleaseLayoutError as error:
                raise UserError(f"{source}: {error}") from None
            frozen += complete[key].size
    unexpected = tuple(k for k in state if k not in expected)
    absent = tuple(k for k in expected if k not in state and k in unused)
    return complete, unexpected, absent, frozen


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def import_release(checkpoint_path, out_dir, dims=None, seeds_from=None) -> ImportReport:
    """Import the release's checkpoint into a new workdir `out_dir` (see the module docstring).

    dims: None (the release's defaults), a dims dict or a JSON file path. seeds_from: a cache
    directory written by `preprocess`, or None. Raises UserError (one line naming the input at
    fault) before anything is written, or removes everything written when a later step fails.
    """
    checkpoint_path, out_dir = pathlib.Path(checkpoint_path), pathlib.Path(out_dir)
    if out_dir.exists() and not (out_dir.is_dir() and not any(out_dir.iterdir())):
        raise UserError(f"--out {out_dir} already exists; give a new directory")
    dims = _read_dims(dims)
    state, unexpected, absent, frozen = checked_state_dict(read_state_dict(checkpoint_path), dims, checkpoint_path)
    params = layout.to_params(state, dims)
    del state
    preset = get_preset("released")
    train_config = dataclasses.replace(preset, model=dims.model_config())
    model = RobustDancer(train_config.model)
    wanted = jax.eval_shape(lambda rng: init_params(model, rng, train_config.data.history_frames),
                            jax.random.key(0))
    if jax.tree.map(lambda leaf: tuple(leaf.shape), wanted) != jax.tree.map(lambda leaf: tuple(leaf.shape), params):
        raise AssertionError("release_layout.to_params does not build the released model's parameter tree")
    dataset = None
    if seeds_from is not None:
        from rd_jax.data.cache import load_cache
        dataset = load_cache(seeds_from, beat_cap=train_config.model.beat_cap)  # DataError: a UserError
    config_dict = train_config.to_dict()
    trainable = sum(int(leaf.size) for leaf in jax.tree.leaves(params))
    record = {"source": str(checkpoint_path.absolute()), "sha256": _sha256(checkpoint_path),
              "dims": dims.to_json(), "trainable_parameters": trainable, "frozen_values_checked": frozen,
              "unexpected_keys": list(unexpected), "absent_unused_keys": list(absent)}
    genres = ()
    with files.atomic_directory(out_dir) as staging:
        (staging / workdir_lib.CONFIG_FILE).write_text(json.dumps(config_dict, indent=2) + "\n")
        workdir_lib.save_model(staging, params, config_dict)
        if dataset is not None:
            seeds.save_style_seeds(dataset, staging / seeds.STYLE_SEEDS_FILE, window=train_config.model.window,
                                   seed_as_exemplar=True)
            genres = tuple(seeds.load_style_seeds(staging / seeds.STYLE_SEEDS_FILE).genres)
        record["seed_genres"] = list(genres)
        files.atomic_write_json(staging / workdir_lib.IMPORTED_MARKER, record)
    return ImportReport(out_dir, trainable, frozen, unexpected, absent, genres)
