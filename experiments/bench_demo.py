"""Wall time of `python -m rd_jax demo` from a cold process: imports, music analysis, model
loading, compilation, the rollout and every output file, as a newcomer runs it.

Target (issue 10): under 1 minute for the default 30 s dance on this project's 2-core CPU
machine. Each run is a fresh interpreter (no compiled program survives between runs); prints
every run's seconds and the demo's own summary of the first.

usage: python experiments/bench_demo.py [--runs 1] [--model WORKDIR] [--seconds 30] [-- DEMO ARGS]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

TARGET_S = 60.0
ROOT = pathlib.Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--model", help="training workdir (default: the bundled model)")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("demo_args", nargs=argparse.REMAINDER, help="more arguments for the demo, after --")
    args = parser.parse_args()
    extra = [a for a in args.demo_args if a != "--"] + (["--model", args.model] if args.model else [])
    print(f"{os.cpu_count()} CPU core(s) visible; target {TARGET_S:.0f} s for a {args.seconds:g} s dance")
    times = []
    for run in range(args.runs):
        with tempfile.TemporaryDirectory() as out:
            command = [sys.executable, "-m", "rd_jax", "demo", "--seconds", str(args.seconds), "--out", out, *extra]
            start = time.perf_counter()
            result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
            times.append(time.perf_counter() - start)
        if result.returncode != 0:
            sys.exit(f"demo failed (exit {result.returncode}):\n{result.stderr[-2000:]}")
        if run == 0:
            summary = result.stdout[result.stdout.index("demo:"):]
            print(summary.rstrip())
        print(f"run {run + 1}: {times[-1]:.1f} s wall, cold process")
    print(f"best {min(times):.1f} s, worst {max(times):.1f} s: "
          f"{'within' if max(times) < TARGET_S else 'OVER'} the {TARGET_S:.0f} s target")


if __name__ == "__main__":
    main()
