"""Time the AIST++ feature extraction on a 20 s, 60 fps sequence (target: under 20 ms).

    .venv/bin/python experiments/bench_features.py [--repeats 50]

The sequence is the golden synthetic motion tiled to 1200 frames, so the geometry is realistic.
Prints the median and best time of kinetic, manual and both features.
"""
import argparse
import pathlib
import statistics
import time

import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from rd_jax.evaluation import features  # noqa: E402

GOLDEN = pathlib.Path(__file__).resolve().parents[1] / "tests" / "data" / "golden_metrics.npz"


def timings(function, joints, repeats):
    function(joints)  # warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function(joints)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3, min(times) * 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    with np.load(GOLDEN) as data:
        joints = np.concatenate(list(data["joints"][:5]))  # 5 x 240 frames = 20 s at 60 fps
    print(f"sequence: {joints.shape[0]} frames x {joints.shape[1]} joints (20 s at 60 fps), {args.repeats} repeats")
    for name, function in (("kinetic", features.kinetic_features), ("manual", features.manual_features),
                           ("kinetic + manual", features.motion_features)):
        median, best = timings(function, joints, args.repeats)
        print(f"  {name:17s} median {median:7.2f} ms   best {best:7.2f} ms")


if __name__ == "__main__":
    main()
