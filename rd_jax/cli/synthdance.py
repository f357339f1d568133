"""`python -m rd_jax synthdance --out DIR [--styles N] [--minutes M] [--seed S]` (rd_jax.synthdance.world)."""
from __future__ import annotations

import time

from rd_jax.errors import UserError, plural
from rd_jax.synthdance.styles import STYLE_ORDER


def add_arguments(parser) -> None:
    parser.add_argument("--out", required=True, help="directory to write the dataset into")
    parser.add_argument("--styles", type=int, default=4,
                        help=f"number of styles, 1..{len(STYLE_ORDER)}, taken in the order "
                             f"{' '.join(STYLE_ORDER)} (default 4)")
    parser.add_argument("--minutes", type=float, default=2.5,
                        help="minutes of dance per style, roughly (default 2.5)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing non-empty output directory")


def run(args) -> int:
    from rd_jax.synthdance.world import write_world

    if not 1 <= args.styles <= len(STYLE_ORDER):
        raise UserError(f"--styles must be between 1 and {len(STYLE_ORDER)}, got {args.styles}")
    if not 0 < args.minutes <= 600:
        raise UserError(f"--minutes must be in (0, 600], got {args.minutes}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    start = time.perf_counter()
    try:
        plan = write_world(args.out, args.styles, args.minutes, args.seed, overwrite=args.overwrite)
    except FileExistsError as error:
        raise UserError(f"{error}; use --overwrite or choose another --out") from None
    seconds = sum(d.duration_s for d in plan.dances)
    print(f"wrote {plural(len(plan.dances), 'dance')} ({seconds / 60:.1f} min) and "
          f"{plural(len(plan.pieces), 'music piece')} of styles {' '.join(plan.styles)} to {args.out} "
          f"in {time.perf_counter() - start:.1f} s")
    return 0
