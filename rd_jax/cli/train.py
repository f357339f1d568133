"""`python -m rd_jax train --config NAME --data CACHE --workdir DIR [--init-from WORKDIR]` (rd_jax.training.train)."""
from __future__ import annotations

import pathlib

from rd_jax.data.files import check_output_folder
from rd_jax.training import config as config_lib
from rd_jax.training.train import build_config, train


def add_arguments(parser):
    parser.add_argument("--config", required=True,
                        help=f"training preset: one of {', '.join(config_lib.preset_names())}")
    parser.add_argument("--data", required=True, help="cache directory written by `python -m rd_jax preprocess`")
    parser.add_argument("--workdir", required=True, help="run directory: config, metrics, checkpoints")
    parser.add_argument("--steps", type=int, help="total steps (overrides the preset's)")
    parser.add_argument("--init-from", type=pathlib.Path, metavar="WORKDIR",
                        help="start from this workdir's best checkpoint and model config (fine-tuning, e.g. "
                             "a workdir written by import-release) instead of a fresh initialisation")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config field, e.g. model.fusion=mt, data.paired=true, batch_size=8")


def run(args):
    check_output_folder(args.workdir, "--workdir")  # before the data is read or anything compiled
    train(build_config(args.config, args.overrides, args.steps, args.init_from), args.data, args.workdir)
    return 0
