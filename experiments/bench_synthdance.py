"""Time SynthDance generation (target: the default world well under a minute).

    .venv/bin/python experiments/bench_synthdance.py [--styles 4] [--minutes 2.5] [--repeats 3]

Writes the world into a temporary directory `repeats` times and prints the best and median wall
time, split into planning + rendering of the music and of the dances, plus what was written.
"""
import argparse
import pathlib
import statistics
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from rd_jax.synthdance import world  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--styles", type=int, default=4)
    parser.add_argument("--minutes", type=float, default=2.5)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    totals = []
    for repeat in range(args.repeats):
        with tempfile.TemporaryDirectory() as scratch:
            start = time.perf_counter()
            plan = world.write_world(pathlib.Path(scratch) / "world", args.styles, args.minutes,
                                     seed=repeat, progress=False)
            totals.append(time.perf_counter() - start)
    start = time.perf_counter()
    for piece in plan.pieces:
        world.render_piece_plan(piece, plan.seed)
    music_s = time.perf_counter() - start
    start = time.perf_counter()
    for dance in plan.dances:
        world.render_dance_plan(dance, plan.seed)
    dance_s = time.perf_counter() - start
    minutes = sum(d.duration_s for d in plan.dances) / 60
    print(f"synthdance --styles {args.styles} --minutes {args.minutes}: {len(plan.dances)} dances "
          f"({minutes:.1f} min at 60 fps), {len(plan.pieces)} pieces")
    print(f"write_world: best {min(totals):.2f} s, median {statistics.median(totals):.2f} s "
          f"over {args.repeats} runs (target: well under 60 s)")
    print(f"  render only: music {music_s:.2f} s, dances {dance_s:.2f} s")


if __name__ == "__main__":
    main()
