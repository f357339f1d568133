"""Speed of the output writers on a 30 s dance (600 frames at 20 fps).

Target (issue 5): the stick-figure mp4 of 600 frames with music in well under a minute on CPU.
Prints seconds per format; run: .venv/bin/python experiments/bench_export.py
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rd_jax import motion, skeleton  # noqa: E402
from rd_jax.export import write_outputs  # noqa: E402

NUM_FRAMES, FPS, SAMPLE_RATE = 600, 20, 44100


def synthetic_dance(num_frames: int) -> np.ndarray:
    """(T, 221) frames: every joint oscillating, the root circling."""
    rng = np.random.default_rng(0)
    phase = np.linspace(0, 12 * np.pi, num_frames)[:, None, None]
    rotations = skeleton.axis_angle_to_matrix(0.4 * np.sin(phase + rng.uniform(0, 6.3, size=(1, 24, 3))))
    root = np.stack([np.cos(phase[:, 0, 0] / 6), np.zeros(num_frames), np.sin(phase[:, 0, 0] / 6)], axis=-1)
    return motion.pack_frames(root, rotations, rng.uniform(size=(num_frames, 2)))


def main() -> None:
    frames = synthetic_dance(NUM_FRAMES)
    with tempfile.TemporaryDirectory() as folder:
        music = Path(folder) / "music.wav"
        t = np.arange(int(35 * SAMPLE_RATE)) / SAMPLE_RATE  # longer than the dance: it gets cut
        soundfile.write(music, 0.3 * np.sin(2 * np.pi * 220 * t), SAMPLE_RATE)
        print(f"{NUM_FRAMES} frames at {FPS} fps ({NUM_FRAMES / FPS:.0f} s of dance)")
        for name in ("npy", "joints", "pkl", "bvh", "mp4"):
            start = time.perf_counter()
            write_outputs(frames, Path(folder) / "dance", formats={name}, fps=FPS, music_path=music,
                          title="benchmark", progress=False)
            print(f"{name:>6}: {time.perf_counter() - start:6.2f} s")
        start = time.perf_counter()
        write_outputs(frames, Path(folder) / "locked", formats={"npy"}, lock_feet=True)
        print(f"foot lock + npy: {time.perf_counter() - start:6.2f} s")


if __name__ == "__main__":
    main()
