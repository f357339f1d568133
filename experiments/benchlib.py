"""Timing helpers shared by the benchmarks: best-of timing, the machine's float32 matmul peak,
XLA's FLOP count of a compiled function, CPU seconds, and what machine this is."""
from __future__ import annotations

import os
import resource
import time

import jax
import jax.numpy as jnp


def best_time(fn, *args, repeats: int = 5) -> float:
    """Seconds of the fastest of `repeats` calls of fn(*args) (outputs waited for)."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def matmul_peak_flops(size: int = 2048, repeats: int = 10, dtype=jnp.float32) -> float:
    """Measured FLOP/s of a jitted (size x size) @ (size x size) matmul, best of `repeats`:
    the practical peak that utilisation figures are quoted against."""
    a = jax.random.normal(jax.random.key(0), (size, size), dtype)
    b = jax.random.normal(jax.random.key(1), (size, size), dtype)
    matmul = jax.jit(jnp.dot)
    jax.block_until_ready(matmul(a, b))  # compile
    return 2 * size ** 3 / best_time(matmul, a, b, repeats=repeats)


def flops_of(compiled) -> float:
    """FLOPs of one call of a compiled function (`jax.jit(f).lower(...).compile()`) according to
    XLA's cost analysis (0 when the backend reports none)."""
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older jax: one dict per program
        analysis = analysis[0] if analysis else {}
    return float((analysis or {}).get("flops", 0.0))


def cpu_seconds(who=resource.RUSAGE_SELF) -> float:
    """User + system CPU time of this process (all its threads; RUSAGE_CHILDREN: of its finished
    children): unlike wall time, it does not grow when other processes share the cores, so it
    tells the cost of the work on a busy machine."""
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


def cpu_model() -> str:
    with open("/proc/cpuinfo") as info:
        return next((line.split(":", 1)[1].strip() for line in info if line.startswith("model name")), "unknown")


def describe_machine() -> str:
    """The JAX devices, the CPU model and its core count, for the first line of a benchmark."""
    devices = jax.devices()
    return (f"{len(devices)} x {devices[0].device_kind} ({jax.default_backend()}), jax {jax.__version__} | "
            f"{cpu_model()} | {os.cpu_count()} CPUs")
