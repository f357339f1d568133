"""Rollout speed: generated frames per second in steady state, compile time, implied FLOP
utilisation against this machine's float32 matmul peak (measured in the same run), memory.

usage: python experiments/bench_rollout.py [--configs tiny paper released] [--batches 1 8 32]
                                           [--seconds 20 60 600] [--timed-chunks 2]

The 600-s songs (issue 28) show that the cost per frame does not grow with the song (the
history buffers span it).

`released` (the authors' model at its default size, rd_jax.released) is printed next to the
authors' PyTorch generate_old measured on the same CPU kinds (see PYTORCH_RELEASE), e.g.
    python experiments/bench_rollout.py --configs released --batches 1 8 --seconds 20

Each case compiles the rollout's chunk program for its song length (the history buffers span
the whole song), runs one chunk to warm up, then times `--timed-chunks` chunks and keeps the
fastest. FLOPs per step are XLA's cost analysis of the compiled chunk (it counts a scan body
once, i.e. one step). The matmul peak is re-measured right after each case and the load average
printed, because on a shared machine both move; the process's CPU time per frame (all threads)
is printed too, as it barely depends on what else runs. Parameters are random: speed does not
depend on their values.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import resource
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

import benchlib  # noqa: E402
from rd_jax.generation.rollout import prepare_rollout  # noqa: E402
from rd_jax.model import RobustDancer, get_config  # noqa: E402

# Steps per timed chunk: enough to dominate the call overhead without long runs of the big model.
CHUNK_STEPS = {"tiny": 50, "paper": 5, "released": 5}
PAPER_TARGETS = "targets on CPU: paper >= 7 frames/s at batch 1, >= 10 at batch 8; tiny >= 500 at batch 1"
# The authors' PyTorch generate_old (random weights, 2 threads, 20 s song; issue 13), by the
# CPU's model name: (its float32 matmul peak, frames/s at batch 1, frames/s at batch 8).
PYTORCH_RELEASE = {"AMD EPYC": ("83 GFLOP/s", 4.24, 7.21),
                   "Intel(R) Xeon(R)": ("200-270 GFLOP/s (AMX)", 9.14, 15.0)}
RELEASED_TARGETS = "targets for released: >= 1.5 x PyTorch's frames/s at batch 1, >= 70 % of the matmul peak at batch 8"




def random_params(model, config, seed=0):
    """Parameters of the right shapes, N(0, 0.02) (no initialiser compilation)."""
    w = config.window
    shapes = jax.eval_shape(model.init, jax.random.key(0), jnp.zeros((1, w, config.frame_dim)),
                            jnp.zeros((1, config.tokens), jnp.int32), jnp.zeros((1, w, config.music_dim)),
                            jnp.zeros((1, w, config.frame_dim)), jnp.zeros((1, w, config.frame_dim)),
                            jnp.ones((1, w), bool))
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: jnp.asarray(0.02 * rng.standard_normal(s.shape, np.float32)), shapes)


def bench_case(name, model, params, batch, seconds, timed_chunks):
    config = model.config
    frames = seconds * 20
    rng = np.random.default_rng(1)
    chunk_steps = CHUNK_STEPS.get(name, 20)
    run = prepare_rollout(
        model, params, rng.standard_normal((batch, config.window, config.frame_dim), np.float32),
        rng.standard_normal((batch, frames, config.music_dim), np.float32),
        rng.integers(0, config.beat_cap + 1, (batch, frames)).astype(np.int32),
        rng.standard_normal((batch, config.window, config.frame_dim), np.float32), chunk_steps=chunk_steps)
    if len(run.chunk_starts) < timed_chunks + 1:
        raise SystemExit(f"{seconds} s is too short for {timed_chunks + 1} chunks of {chunk_steps} steps")
    start = time.perf_counter()
    compiled = run.run_chunk.lower(params, run.state, run.inputs, jnp.int32(run.chunk_starts[0])).compile()
    compile_s = time.perf_counter() - start
    analysis = compiled.cost_analysis()
    analysis = analysis[0] if isinstance(analysis, (list, tuple)) else analysis
    flops_per_step = float(analysis.get("flops", 0.0))
    memory = compiled.memory_analysis()
    state = jax.block_until_ready(compiled(params, run.state, run.inputs, jnp.int32(run.chunk_starts[0])))
    times, cpu_times = [], []
    for first_t in run.chunk_starts[1:timed_chunks + 1]:
        start, cpu_start = time.perf_counter(), benchlib.cpu_seconds()
        state = jax.block_until_ready(compiled(params, state, run.inputs, jnp.int32(first_t)))
        times.append(time.perf_counter() - start)
        cpu_times.append(benchlib.cpu_seconds() - cpu_start)
    chunk_s = min(times)
    cpu_per_frame = min(cpu_times) / (batch * chunk_steps)
    peak_flops = benchlib.matmul_peak_flops()
    frames_per_s = batch * chunk_steps / chunk_s
    utilisation = flops_per_step * chunk_steps / chunk_s / peak_flops
    program_mb = (memory.argument_size_in_bytes + memory.output_size_in_bytes + memory.temp_size_in_bytes) / 2**20
    print(f"{name:5s} batch {batch:3d} song {seconds:3d} s | {frames_per_s:9.1f} frames/s "
          f"({1e3 * chunk_s / chunk_steps:8.2f} ms/step) | compile {compile_s:6.1f} s | "
          f"{flops_per_step / batch / 1e9:6.3f} GFLOP/frame, utilisation {100 * utilisation:5.1f} % | "
          f"program {program_mb:8.1f} MiB, process peak RSS {peak_rss_mib():8.1f} MiB | "
          f"peak {peak_flops / 1e9:5.1f} GFLOP/s, load {os.getloadavg()[0]:4.1f} | "
          f"{1e3 * cpu_per_frame:7.1f} CPU-ms/frame ({1 / cpu_per_frame:6.1f} frames per CPU-second)", flush=True)
    return frames_per_s, utilisation




def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["tiny", "paper"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8, 32])
    parser.add_argument("--seconds", nargs="+", type=int, default=[20, 60, 600])
    parser.add_argument("--timed-chunks", type=int, default=3)
    args = parser.parse_args()
    print(benchlib.describe_machine(), f"| utilisation against the "
          "float32 matmul peak (2048^3, best of 10) measured after each case")
    print(PAPER_TARGETS)
    for name in args.configs:
        config = get_config(name)
        model = RobustDancer(config)
        params = random_params(model, config)
        for seconds in args.seconds:
            for batch in args.batches:
                frames_per_s, utilisation = bench_case(name, model, params, batch, seconds, args.timed_chunks)
                if name == "released":
                    compare_with_pytorch(batch, seconds, frames_per_s, utilisation)


def compare_with_pytorch(batch: int, seconds: int, frames_per_s: float, utilisation: float):
    """One line: this case against the authors' PyTorch generate_old on this CPU kind."""
    row = next((value for kind, value in PYTORCH_RELEASE.items() if benchlib.cpu_model().startswith(kind)), None)
    if row is None or batch not in (1, 8) or seconds != 20:
        return
    peak, *reference = row
    pytorch = reference[0 if batch == 1 else 1]
    target = (f"target >= {1.5 * pytorch:.1f} frames/s" if batch == 1 else "target >= 70 % of peak")
    met = frames_per_s >= 1.5 * pytorch if batch == 1 else utilisation >= 0.7
    print(f"  vs PyTorch release on this CPU kind (peak {peak}): {pytorch:g} frames/s at batch {batch} -> "
          f"{frames_per_s / pytorch:.2f} x; {target}: {'met' if met else 'NOT met'} | {RELEASED_TARGETS}",
          flush=True)


if __name__ == "__main__":
    main()
