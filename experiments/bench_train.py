"""Training throughput (samples/s) of the `tiny` and `paper` models, with the FLOP utilisation
implied by the same machine's measured float32 matmul peak.

    .venv/bin/python experiments/bench_train.py                       # default grid
    .venv/bin/python experiments/bench_train.py --case paper:8 --steps 3
    .venv/bin/python experiments/bench_train.py --case synthdance:16 --steps 3 \
        --set model.latent_dim=16 --set latent_samples=16              # a preset with overrides

Each case compiles the real jitted train step (forward, backward, clipped Adam) with the
preset's own objective (self-fed steps, latent samples, ... as `train` builds it) on a random
batch, then times `--steps` steps. FLOPs per step come from XLA's cost analysis of that
compiled step. The float32 matmul peak (2048^3, jitted, best of 10) is measured again right
after each case and its utilisation quoted against that figure, with the load average and the
step's CPU seconds (all threads: unlike wall time it barely depends on what else runs), since
on a shared machine the peak moves with the load. The `released` rows print the authors'
PyTorch release on the same CPU kind next to them (issue 28).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import benchlib  # noqa: E402
from rd_jax.model.robust_dancer import RobustDancer, init_params  # noqa: E402
from rd_jax.training import config as config_lib, objective, parallel, state as state_lib  # noqa: E402
from rd_jax.training.train import config_loss_fn  # noqa: E402

DEFAULT_CASES = ("tiny:4", "tiny:16", "tiny:64", "paper:1", "paper:4", "paper:8", "released:8")
# The authors' PyTorch release's training step at batch 8 (samples/s), by CPU model (issue 28).
PYTORCH_TRAIN = {"AMD EPYC": 3.82}
TARGETS = "targets (issue 28): released and paper at batch 8 >= 70 % of the peak; released >= 1.5 x PyTorch"


def random_batch(config: config_lib.TrainConfig, batch_size: int, seed: int = 0) -> dict:
    """A sampler-shaped batch of random values (throughput does not depend on the data)."""
    rng = np.random.default_rng(seed)
    batch = objective.example_batch(config.model, config.data.history_frames, batch_size, config.self_fed_steps)
    for name, value in batch.items():
        if value.dtype == np.float32:
            batch[name] = rng.normal(size=value.shape).astype(np.float32)
    batch["beats"] = rng.integers(0, config.model.beat_cap + 1, size=batch["beats"].shape).astype(np.int32)
    return batch


def compile_case(preset: str, batch_size: int, overrides=()):
    """-> (compiled train step, train state, batch, rng, compile seconds) of a preset at a batch
    size, with the preset's own objective, on a random batch (also experiments/profile_train.py)."""
    config = config_lib.apply_overrides(config_lib.get_preset(preset), [*overrides, f"batch_size={batch_size}"])
    mesh = parallel.make_mesh(jax.devices()[:1])
    model = RobustDancer(config.model)
    optimizer = state_lib.make_optimizer(config)
    create = lambda rng: state_lib.create_train_state(
        init_params(model, rng, config.data.history_frames), optimizer)
    train_state = jax.jit(create, out_shardings=parallel.replicated(mesh))(jax.random.key(0))
    train_step = state_lib.make_train_step(config_loss_fn(model, config), optimizer,
                                           state_lib.learning_rate_schedule(config), mesh)
    batch = parallel.place_batch(random_batch(config, batch_size), mesh)
    base_rng = jax.random.key(1)
    start = time.perf_counter()
    compiled = train_step.lower(train_state, batch, base_rng).compile()
    return compiled, train_state, batch, base_rng, time.perf_counter() - start


def bench_case(preset: str, batch_size: int, steps: int, overrides=()) -> dict:
    compiled, train_state, batch, base_rng, compile_s = compile_case(preset, batch_size, overrides)
    flops_per_step = benchlib.flops_of(compiled)
    train_state, metrics = compiled(train_state, batch, base_rng)  # warm-up step
    jax.block_until_ready(metrics)
    start, cpu_start = time.perf_counter(), benchlib.cpu_seconds()
    for _ in range(steps):
        train_state, metrics = compiled(train_state, batch, base_rng)
    jax.block_until_ready(metrics)
    step_s = (time.perf_counter() - start) / steps
    cpu_s = (benchlib.cpu_seconds() - cpu_start) / steps
    peak = benchlib.matmul_peak_flops()
    return {"preset": preset, "batch": batch_size, "compile_s": compile_s, "step_s": step_s, "cpu_s": cpu_s,
            "samples_per_s": batch_size / step_s, "gflop_per_sample": flops_per_step / batch_size / 1e9,
            "utilisation": flops_per_step / step_s / peak, "peak": peak, "load": os.getloadavg()[0]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", action="append", metavar="PRESET:BATCH",
                        help=f"cases to run (default {' '.join(DEFAULT_CASES)})")
    parser.add_argument("--steps", type=int, default=5, help="timed steps per case, after compilation")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="config override applied to every case, as `train --set`")
    args = parser.parse_args(argv)
    cases = [(name, int(batch)) for name, batch in (case.split(":") for case in (args.case or DEFAULT_CASES))]
    print(f"{benchlib.describe_machine()} | utilisation against the "
          "float32 matmul peak (2048^3, jitted, best of 10) measured right after each case")
    print(TARGETS)
    print(f"{'preset':>8} {'batch':>5} {'compile s':>9} {'step s':>8} {'CPU s':>7} {'samples/s':>10} "
          f"{'GFLOP/sample':>12} {'util':>6} {'peak GFLOP/s':>12} {'load':>5}")
    pytorch = next((value for kind, value in PYTORCH_TRAIN.items() if benchlib.cpu_model().startswith(kind)), None)
    for preset, batch_size in cases:
        r = bench_case(preset, batch_size, args.steps, args.overrides)
        print(f"{r['preset']:>8} {r['batch']:>5} {r['compile_s']:>9.1f} {r['step_s']:>8.4f} {r['cpu_s']:>7.3f} "
              f"{r['samples_per_s']:>10.3g} {r['gflop_per_sample']:>12.3f} {r['utilisation']:>6.1%} "
              f"{r['peak'] / 1e9:>12.1f} {r['load']:>5.1f}", flush=True)
        if preset == "released" and batch_size == 8 and pytorch is not None and not args.overrides:
            print(f"  vs the PyTorch release on this CPU kind: {pytorch:g} samples/s -> "
                  f"{r['samples_per_s'] / pytorch:.2f} x", flush=True)


if __name__ == "__main__":
    main()
