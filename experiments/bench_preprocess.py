"""Time `preprocess` on a synthetic AIST++ tree and extrapolate to the real dataset.

Real AIST++: 1408 sequences, 18694 s of 60 fps motion in total (about 13.3 s each), and
60 music pieces. The tree written here has sequences of that average length spread over all
ten genres, and music pieces of --music-seconds each. Three timed runs on the same output:
the music jobs alone, the sequence jobs alone, and a no-op resume.

    .venv/bin/python experiments/bench_preprocess.py [--sequences 60] [--workers 2]
"""
from __future__ import annotations

import argparse
import pathlib
import shutil
import sys
import tempfile
import time

import numpy as np
import soundfile

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]
from aist_fixture import WAV_RATE, beat_stopping_motion, click_track  # noqa: E402

from rd_jax.data import aist  # noqa: E402
from rd_jax.data.preprocess import preprocess  # noqa: E402

REAL_SEQUENCES, REAL_SECONDS, REAL_MUSIC = 1408, 18694.0, 60


def write_tree(root: pathlib.Path, num_sequences: int, num_music: int, music_seconds: float, seed=0):
    rng = np.random.default_rng(seed)
    music_ids = [f"m{aist.GENRES[i % 10]}{i // 10}" for i in range(num_music)]
    (root / "aist" / "motions").mkdir(parents=True)
    (root / "aist" / "splits").mkdir()
    (root / "music").mkdir()
    for music_id in music_ids:
        soundfile.write(root / "music" / f"{music_id}.wav",
                        click_track(aist.music_tempo(music_id), music_seconds), WAV_RATE)
    names, total_seconds = [], 0.0
    for i in range(num_sequences):
        music_id = music_ids[i % num_music]
        seconds = rng.uniform(0.5, 1.5) * REAL_SECONDS / REAL_SEQUENCES
        total_seconds += seconds
        name = f"g{music_id[1:3]}_sBM_cAll_d{i % 30 + 1:02d}_{music_id}_ch{i // num_music + 1:02d}"
        poses, trans = beat_stopping_motion(rng, int(seconds * 60), aist.music_tempo(music_id))
        aist.write_motion_pkl(root / "aist" / "motions" / f"{name}.pkl", poses, trans, 90.0)
        names.append(name)
    for split in ("train", "val", "test"):
        chosen = names if split == "train" else names[:2]
        (root / "aist" / "splits" / f"crossmodal_{split}.txt").write_text("\n".join(chosen) + "\n")
    (root / "aist" / "ignore_list.txt").write_text("")
    return total_seconds


def timed(label, *args, **kwargs):
    start = time.perf_counter()
    summary = preprocess(*args, progress=False, **kwargs)
    elapsed = time.perf_counter() - start
    print(f"{label}: {elapsed:.2f} s  {summary}")
    return elapsed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=60)
    parser.add_argument("--music", type=int, default=10)
    parser.add_argument("--music-seconds", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    root = pathlib.Path(tempfile.mkdtemp(prefix="bench_preprocess_"))
    try:
        motion_seconds = write_tree(root, args.sequences, args.music, args.music_seconds)
        src, out = (root / "aist", root / "music"), root / "cache"
        timed("warm-up (all jobs)", *src, out, workers=args.workers)
        for folder in ("music", "motions"):
            for path in (out / folder).glob("*.npz"):
                path.unlink()
            seconds = timed(f"{folder} jobs only", *src, out, workers=args.workers)
            if folder == "music":
                music_time = seconds
            else:
                sequence_time = seconds
        noop = timed("resume, nothing to do", *src, out, workers=args.workers)
    finally:
        shutil.rmtree(root)
    per_second = sequence_time / motion_seconds
    per_music = music_time / args.music
    implied = per_second * REAL_SECONDS + per_music * REAL_MUSIC
    print(f"sequences: {args.sequences / sequence_time:.1f} per s "
          f"({motion_seconds / args.sequences:.1f} s of 60 fps motion each, {args.workers} workers)")
    print(f"music: {per_music:.2f} s per {args.music_seconds:.0f} s piece")
    print(f"implied for AIST++ ({REAL_SEQUENCES} sequences, {REAL_SECONDS:.0f} s, {REAL_MUSIC} music "
          f"pieces of {args.music_seconds:.0f} s): {implied:.0f} s = {implied / 60:.1f} min "
          f"(+ no-op resume scan {noop:.1f} s per {args.sequences} sequences)")


if __name__ == "__main__":
    main()
