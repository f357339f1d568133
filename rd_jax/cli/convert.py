"""`python -m rd_jax convert IN OUT [--to pkl|npy|joints] [--fps N]` (rd_jax.export.convert)."""
from __future__ import annotations

import pathlib

from rd_jax import motion
from rd_jax.export.convert import FORMATS, convert, output_format
from rd_jax.export.motion_files import joints_sidecar


def add_arguments(parser):
    parser.add_argument("input", type=pathlib.Path, help="a .pkl, a (T, 219|221) .npy or a (T, 24, 3) .npy")
    parser.add_argument("output", type=pathlib.Path,
                        help="output file (.pkl, .npy or .joints.npy), or with --to an existing directory "
                             "to write <input name>.<format suffix> into")
    parser.add_argument("--to", choices=FORMATS, default=None,
                        help="output format (default: from the output name)")
    parser.add_argument("--fps", type=int, default=motion.FPS,
                        help="output frame rate for pkl/joints outputs from a pkl input: a divisor "
                             "of the source rate, e.g. 60 keeps AIST++'s rate (default 20)")


def run(args):
    target = args.to or output_format(args.output)
    written = convert(args.input, args.output, target, fps=args.fps)
    rate = f", {args.fps} fps in {joints_sidecar(written).name}" if target == "joints" else ""
    print(f"wrote {written} ({target}{rate})")
    return 0
