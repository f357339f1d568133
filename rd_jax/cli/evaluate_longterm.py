"""`python -m rd_jax evaluate-longterm --pred DIR --gt DIR --json OUT --plot OUT.png`
(rd_jax.evaluation.longterm)."""
from __future__ import annotations

from rd_jax.cli.evaluate import input_lines
from rd_jax.data import files
from rd_jax.errors import plural
from rd_jax.evaluation import longterm, protocols
from rd_jax.evaluation.scoring import GT_SPLIT_CHOICES


def add_arguments(parser):
    parser.add_argument("--pred", required=True, help="directory of long generated motions")
    parser.add_argument("--gt", required=True, help="directory of GT motions, or the AIST++ root with --gt-split")
    parser.add_argument("--gt-split", choices=GT_SPLIT_CHOICES,
                        help="read GT from <gt>/motions by AIST++ split minus the ignore list")
    parser.add_argument("--protocol", default="robustdancer", choices=sorted(protocols.PROTOCOLS),
                        help="fps, zero start and kinetic variant of the features (default robustdancer)")
    parser.add_argument("--interval", type=float, default=3.0, help="seconds between anchors (default 3)")
    parser.add_argument("--window", type=float, default=1.0, help="seconds of motion per anchor (default 1)")
    parser.add_argument("--json", required=True, help="output JSON file")
    parser.add_argument("--plot", required=True, help="output PNG file")


def run(args):
    files.check_output_file(args.json)
    files.check_output_file(args.plot)
    protocol = protocols.get_protocol(args.protocol)
    print(protocol.summary_line())
    result = longterm.evaluate_longterm(args.pred, args.gt, args.gt_split, protocol, args.interval, args.window)
    longterm.plot_curve(result, args.plot)
    files.atomic_write_json(args.json, result)
    print("\n".join(input_lines(result["inputs"])))
    for anchor, value, count in zip(result["anchors_s"], result["FID_k"], result["generated_windows"]):
        print(f"  {anchor:7.1f} s  FID_k {'n/a' if value is None else f'{value:.3f}'}  ({plural(count, 'window')})")
    print(f"wrote {args.json} and {args.plot}")
    return 0
