"""`python -m rd_jax import-release CKPT --out WORKDIR [--dims DIMS.json] [--seeds-from CACHE]`:
the authors' released checkpoint as a workdir, without torch (rd_jax.release_import)."""
from __future__ import annotations

import pathlib

from rd_jax.errors import plural
from rd_jax.release_import import import_release


def add_arguments(parser):
    parser.add_argument("checkpoint", type=pathlib.Path, metavar="CKPT",
                        help="the release's torch.save(model.state_dict()) file (.pt, zip format) or an .npz "
                             "of the same keys")
    parser.add_argument("--out", required=True, type=pathlib.Path, metavar="WORKDIR",
                        help="new workdir to create")
    parser.add_argument("--dims", type=pathlib.Path, metavar="DIMS.json",
                        help="the model's dimensions (heads, head width, layers) as a JSON object; default: "
                             "the release's defaults (d 640, 10 heads x 64, 12 layers)")
    parser.add_argument("--seeds-from", type=pathlib.Path, metavar="CACHE",
                        help="preprocessed AIST++ cache to store per-genre seed motions from")


def run(args):
    report = import_release(args.checkpoint, args.out, args.dims, args.seeds_from)
    print(f"imported {args.checkpoint}: {report.trainable_parameters:,} trainable parameters"
          f"{f', {report.frozen_values_checked:,} frozen table values checked' if report.frozen_values_checked else ''}"
          f" -> {report.workdir}")
    if report.unexpected_keys:
        print(f"ignored {plural(len(report.unexpected_keys), 'key')} the model does not have: "
              f"{', '.join(report.unexpected_keys)}")
    if report.absent_unused_keys:
        print(f"absent, set to zero (they reach no output): {', '.join(report.absent_unused_keys)}")
    if report.seed_genres:
        print(f"style seeds for {' '.join(report.seed_genres)} from {args.seeds_from}")
    else:
        print("no style seeds stored: pass --seed-motion to generate (or import again with --seeds-from CACHE)")
    return 0
