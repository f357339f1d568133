"""`python -m rd_jax <command>`: one entry point for every job.

Each command lives in its own module, which defines `add_arguments(parser)` and `run(args)`.
Modules are imported only when their command runs, so `--help` stays fast.
"""
from __future__ import annotations

import argparse
import importlib
import sys

# command -> (module, one-line help)
COMMANDS = {
    "preprocess": ("rd_jax.data.preprocess", "turn an AIST++ tree into a training cache"),
    "convert": ("rd_jax.data.convert", "convert between AIST++ .pkl, 219-D .npy and joints .npy"),
    "evaluate": ("rd_jax.evaluation.cli", "score generated dances under a named protocol"),
    "evaluate-longterm": ("rd_jax.evaluation.longterm", "FID_k over time for long generated dances"),
    "train": ("rd_jax.training.train", "train a model on a preprocessed cache"),
    "generate": ("rd_jax.generation.generate", "generate dances for music files from a checkpoint"),
    "synthdance": ("rd_jax.synthdance.cli", "write the procedural SynthDance dataset in AIST++ format"),
    "demo": ("rd_jax.demo", "generate 30 s of dance with the bundled model"),
    "import-release": ("rd_jax.release_import", "the authors' released checkpoint as a workdir, without torch"),
}


class UserError(Exception):
    """Bad input from the user: printed as one clear line, exit status 2, no traceback."""


def build_parser(commands=COMMANDS) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m rd_jax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="<command>", required=True)
    for name, (module, help_text) in commands.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if not argv or argv[0] not in COMMANDS:
        parser.parse_args(argv)  # prints usage / the command list and exits
        return 2
    name, rest = argv[0], argv[1:]
    module = importlib.import_module(COMMANDS[name][0])
    command_parser = argparse.ArgumentParser(prog=f"python -m rd_jax {name}", description=COMMANDS[name][1])
    module.add_arguments(command_parser)
    args = command_parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
