"""Long-song behaviour of a trained checkpoint: time, memory and motion speed over a long dance.

usage: python experiments/long_song.py --checkpoint WORKDIR --music SONG [--minutes 10]
                                       [--style BR] [--loop]

The song is analysed once (or, with --loop, its first 8 s are repeated, as the paper's
long-term experiment repeats its test music); the dance starts from the first stored seed
of the style. Prints the analysis and rollout wall times, generated frames per second, the
peak resident memory of this process, and the mean joint speed of every 20 s window with its
ratio to the first window (a frozen dance drives the ratio towards 0), for world and for
root-relative joints, and how far the root travelled.
"""
from __future__ import annotations

import argparse
import pathlib
import resource
import time

import numpy as np

from rd_jax import motion, workdir
from rd_jax.data import music, seeds
from rd_jax.generation import inputs, rollout
from rd_jax.model import RobustDancer

WINDOW_S = 20


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True, type=pathlib.Path)
    parser.add_argument("--music", required=True, type=pathlib.Path)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--style", default="BR")
    parser.add_argument("--loop", action="store_true", help="repeat the song's first 8 s")
    args = parser.parse_args()

    loaded = workdir.load_checkpoint_for_inference(args.checkpoint)
    model = RobustDancer(loaded.model_config)
    frames = int(args.minutes * 60 * motion.FPS)
    start = time.perf_counter()
    analysis = music.analyze_music(args.music)
    if args.loop:
        cut = 8 * motion.FPS
        analysis = analysis._replace(features=analysis.features[:cut], onset_frames=analysis.onset_frames[
            analysis.onset_frames < cut], beat_frames=analysis.beat_frames[analysis.beat_frames < cut])
    song = inputs.loop_music(analysis, frames, "onset", loaded.model_config.beat_cap)
    analysis_s = time.perf_counter() - start
    seed, exemplar = seeds.load_style_seeds(args.checkpoint / seeds.STYLE_SEEDS_FILE).for_genre(args.style)

    start = time.perf_counter()
    dance = rollout.rollout(model, {"params": loaded.params}, seed[:1], song.features[None],
                            song.frames_to_next_beat[None], exemplar[:1], progress=True)[0]
    rollout_s = time.perf_counter() - start
    joints = motion.frames_to_joints(dance.astype(np.float64))
    window = WINDOW_S * motion.FPS

    def window_means(positions):
        speed = np.linalg.norm(np.diff(positions, axis=0), axis=-1).mean(axis=-1) * motion.FPS
        return speed[:len(speed) // window * window].reshape(-1, window).mean(axis=1)

    print(f"{args.minutes:g} min = {frames} frames, step {loaded.step} of {args.checkpoint}")
    print(f"music analysis {analysis_s:.1f} s; rollout (compile included) {rollout_s:.1f} s = "
          f"{(frames - 40) / rollout_s:.0f} frames/s; finite: {bool(np.isfinite(dance).all())}")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")
    # world joints include the root's travel; root-relative joints show whether the body moves
    for name, positions in (("world", joints), ("root-relative", joints - joints[:, :1])):
        means = window_means(positions)
        print(f"{name} mean joint speed per {WINDOW_S} s window (m/s): {np.array2string(means, precision=3)}")
        print(f"  ratio to the first window: min {means.min() / means[0]:.2f}, max {means.max() / means[0]:.2f}")
    print(f"root travelled {np.linalg.norm(dance[-1, :3] - dance[0, :3]):.1f} m")


if __name__ == "__main__":
    main()
