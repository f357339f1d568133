"""Wall time of `python -m rd_jax demo` in fresh processes: imports, music analysis, model
loading, compilation, the rollout and every output file, as a newcomer runs it.

Targets (issue 28): the 30-s demo <= 25 s from a cold process with an empty compilation
cache; `--seconds 288` (with a 288-s song) <= 45 s cold and <= 25 s on a second run, on 2 cores.

Every run is a fresh interpreter. The runs share one compilation cache in a temporary folder
that starts empty, so run 1 is the cold case (what a fresh clone sees) and the later ones the
second-run case (the cache on by default, rd_jax.compilation_cache); `--no-cache` runs with
RD_JAX_NO_COMPILATION_CACHE=1 instead. Each run's line gives its wall seconds, the demo's CPU
seconds (all its threads and children: unlike wall time it barely depends on what else runs),
the load average, and the float32 matmul peak (2048^3, jitted, best of 10) measured by this
process right after the run, so a figure always comes with the machine's state when it was
taken. Prints the demo's own summary of the first run.

usage: python experiments/bench_demo.py [--runs 2] [--model WORKDIR] [--seconds 30] [--no-cache]
                                        [-- DEMO ARGS, e.g. --music SONG]
"""
from __future__ import annotations

import argparse
import os
import pathlib
import resource
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

ROOT = pathlib.Path(__file__).resolve().parents[1]
# (cold target, warm target) in seconds by dance length, from issue 28
TARGETS = {30.0: (25.0, None), 288.0: (45.0, 25.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--model", help="training workdir (default: the bundled model)")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--no-cache", action="store_true", help="no persistent compilation cache in any run")
    parser.add_argument("demo_args", nargs=argparse.REMAINDER, help="more arguments for the demo, after --")
    args = parser.parse_args()
    import benchlib  # JAX in this process only for the peak; each demo is its own process

    extra = [a for a in args.demo_args if a != "--"] + (["--model", args.model] if args.model else [])
    cold_target, warm_target = TARGETS.get(args.seconds, (None, None))
    print(f"{benchlib.describe_machine()} | {args.seconds:g} s dance | "
          f"targets: cold {cold_target or '-'} s, second run {warm_target or '-'} s")
    print(f"float32 matmul peak before the runs: {benchlib.matmul_peak_flops() / 1e9:.1f} GFLOP/s, "
          f"load {os.getloadavg()[0]:.1f}")
    times = []
    with tempfile.TemporaryDirectory(prefix="rd_jax_bench_cache_") as cache:
        env = {key: value for key, value in os.environ.items()
               if key not in ("JAX_COMPILATION_CACHE_DIR", "RD_JAX_NO_COMPILATION_CACHE")}
        env.update({"RD_JAX_NO_COMPILATION_CACHE": "1"} if args.no_cache else {"JAX_COMPILATION_CACHE_DIR": cache})
        for run in range(args.runs):
            with tempfile.TemporaryDirectory() as out:
                command = [sys.executable, "-m", "rd_jax", "demo", "--seconds", str(args.seconds), "--out", out,
                           *extra]
                start, cpu_start = time.perf_counter(), benchlib.cpu_seconds(resource.RUSAGE_CHILDREN)
                result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, env=env)
                times.append(time.perf_counter() - start)
                cpu = benchlib.cpu_seconds(resource.RUSAGE_CHILDREN) - cpu_start
            if result.returncode != 0:
                sys.exit(f"demo failed (exit {result.returncode}):\n{result.stderr[-2000:]}")
            if run == 0:
                print(result.stdout[result.stdout.index("demo:"):].rstrip())
            kind = "no cache" if args.no_cache else ("cold, empty cache" if run == 0 else "second run, warm cache")
            target = cold_target if (run == 0 or args.no_cache) else warm_target
            verdict = "" if target is None else f" ({'within' if times[-1] <= target else 'OVER'} {target:g} s)"
            print(f"run {run + 1} ({kind}): {times[-1]:.1f} s wall{verdict}, {cpu:.1f} CPU-s | "
                  f"load {os.getloadavg()[0]:.1f}, peak {benchlib.matmul_peak_flops() / 1e9:.1f} GFLOP/s after it",
                  flush=True)
    print(f"best {min(times):.1f} s, worst {max(times):.1f} s")


if __name__ == "__main__":
    main()
