"""Where a preset's training step spends its time: XLA's per-operation times from a JAX profiler
trace of a few steps, grouped by what each operation computes.

    .venv/bin/python experiments/profile_train.py --case released:8
    .venv/bin/python experiments/profile_train.py --case synthdance:16 --top 30

The step is experiments/bench_train.py's (the preset's own objective, a random batch). Each XLA
CPU operation (a "thunk": a fused loop, a YNNPACK or Eigen matmul) is one event of the trace;
its HLO metadata says which JAX operation it came from, so each falls into the self-fed steps
(inside the objective's scan), the forward pass, the backward pass (`transpose(...)`) or the
optimiser update (neither). Matmul events come with their FLOPs (from
the HLO's shapes) and rate. Operations may run two at a time on the two cores, so the times add
up to more than the step's wall time (the profiler slows the step too); and a matmul that XLA
hands to Eigen rather than YNNPACK (most of the backward's weight gradients) ends its event
before its work is done, so the backward's matmul rate is overstated and its time shows in
the operations beside it.
"""
from __future__ import annotations

import argparse
import collections
import gzip
import json
import math
import pathlib
import re
import sys
import tempfile
import time

import jax

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import bench_train  # noqa: E402
import benchlib  # noqa: E402

NOT_OPERATIONS = ("ThunkExecutor", "$", "Pjit", "Slinky", "PjRt", "Common", "Threadpool", "Python", "Parse",
                  "Allocate")


def hlo_facts(hlo_text: str):
    """-> ({instruction: op_name metadata}, {instruction: matmul FLOPs}) of a compiled module's text."""
    shapes = {m.group(1): [int(d) for d in m.group(2).split(",") if d]
              for m in re.finditer(r"%([\w.\-]+) = \w+\[([\d,]*)\]", hlo_text)}
    bodies = {m.group(1): m.group(2) for m in re.finditer(r"^%([\w.\-]+) \(.*?\) -> .*?\{\n(.*?)\n\}", hlo_text,
                                                            re.M | re.S)}

    def dot_flops(text):
        total = 0
        for m in re.finditer(r"= \w+\[([\d,]*)\]\S* dot\(%([\w.\-]+), %[\w.\-]+\).*?lhs_contracting_dims=\{([\d,]*)\}",
                             text):
            out = [int(d) for d in m.group(1).split(",") if d]
            lhs = shapes.get(m.group(2), [])
            total += 2 * math.prod(out) * math.prod(lhs[int(i)] for i in m.group(3).split(",") if i)
        return total

    op_names, flops = {}, {}
    for m in re.finditer(r"^\s*(?:ROOT )?%([\w.\-]+) = (.*)$", hlo_text, re.M):
        name, rest = m.group(1), m.group(2)
        meta = re.search(r'op_name="([^"]*)"', rest)
        op_names[name] = meta.group(1) if meta else ""
        called = re.search(r"calls=%([\w.\-]+)", rest)
        if " dot(" in rest:
            flops[name] = dot_flops(m.group(0))
        elif called and "dot(" in bodies.get(called.group(1), ""):
            flops[name] = dot_flops(bodies[called.group(1)])
    return op_names, flops


def phase_of(op_name: str) -> str:
    if "while" in op_name:
        return "self-fed steps"
    if "transpose(" in op_name:
        return "backward"
    if "jvp(" in op_name:
        return "forward"
    return "optimiser and the rest"


def trace_events(directory: pathlib.Path):
    trace = sorted(directory.glob("plugins/profile/*/perfetto_trace.json.gz"))[-1]
    with gzip.open(trace) as stream:
        events = json.load(stream)["traceEvents"]
    return [e for e in events if e.get("ph") == "X" and " " not in e["name"]
            and not e["name"].startswith(NOT_OPERATIONS)]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="released:8", metavar="PRESET:BATCH")
    parser.add_argument("--steps", type=int, default=3, help="traced steps, after a warm-up step")
    parser.add_argument("--top", type=int, default=20, help="operations listed one by one")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides")
    args = parser.parse_args(argv)
    preset, batch_size = args.case.split(":")
    compiled, state, batch, rng, _ = bench_train.compile_case(preset, int(batch_size), args.overrides)
    op_names, flops = hlo_facts(compiled.as_text())
    state, metrics = compiled(state, batch, rng)
    jax.block_until_ready(metrics)
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(args.steps):
                state, metrics = compiled(state, batch, rng)
            jax.block_until_ready(metrics)
        wall = (time.perf_counter() - start) / args.steps
        events = trace_events(pathlib.Path(folder))
    per_step = lambda microseconds: microseconds / args.steps / 1e3  # -> ms per step
    print(f"{benchlib.describe_machine()} | {args.case}: {wall:.3f} s a step while traced, "
          f"{len(events) // args.steps} operations a step")
    groups = collections.defaultdict(lambda: [0.0, 0, 0])
    by_operation = collections.defaultdict(lambda: [0.0, 0])
    for event in events:
        name = event["name"]
        kind = "matmul" if name in flops else "other"
        group = groups[(phase_of(op_names.get(name, "")), kind)]
        group[0] += event["dur"]
        group[1] += 1
        group[2] += flops.get(name, 0)
        by_operation[name][0] += event["dur"]
        by_operation[name][1] += 1
    total = sum(group[0] for group in groups.values())
    print(f"{'phase':>24} {'kind':>7} {'ms/step':>9} {'share':>6} {'ops/step':>8} {'GFLOP/s':>8}")
    for (phase, kind), (duration, count, work) in sorted(groups.items(), key=lambda item: -item[1][0]):
        rate = f"{work / duration / 1e3:8.1f}" if work else f"{'':>8}"
        print(f"{phase:>24} {kind:>7} {per_step(duration):9.1f} {duration / total:6.1%} "
              f"{count // args.steps:8d} {rate}")
    print(f"{'all':>24} {'':>7} {per_step(total):9.1f}")
    print(f"\nthe {args.top} longest operations (ms per step; JAX operation)")
    for name, (duration, count) in sorted(by_operation.items(), key=lambda item: -item[1][0])[:args.top]:
        rate = f" {flops[name] * count / duration / 1e3:6.1f} GFLOP/s" if flops.get(name) else ""
        print(f"{per_step(duration):8.2f} {name}{rate}: {op_names.get(name, '')[-90:]}")


if __name__ == "__main__":
    main()
