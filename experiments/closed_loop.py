"""Closed-loop health of a trained model: does the dancer stay on the floor and in the frame?

    python experiments/closed_loop.py [--model rd_jax/assets/bundled_model] [--seconds 30]
                                      [--samples 2] [--music FILE:GENRE ...] [--json OUT]

Generates `--seconds` of dance (2 s seed included) for each bundled CC0 clip in the style the
demo uses, and for every `--music FILE:GENRE`, from the first `--samples` stored seeds of that
style, in one batch per song (rd_jax.generate). For every dance it prints, over the generated
frames:
- travel: the largest horizontal distance of the root from where the seed left it (m);
- root height range (m) and how far the lowest joint sinks below the seed's floor (the
  lowest joint height over the seed; m, 0 when it never does);
- body speed: the mean root-relative joint speed (m/s) against the seed's, so a frozen body
  shows as a ratio near 0;
- torso tilt: the angle of the pelvis-to-neck line from vertical (degrees), median and max;
- and every long-dance measure of rd_jax.evaluation.long_dance (per-20-s body speed, travel
  max/final, pelvis height, BeatAlign against the song's beat_track beats and shifted beats),
  with its pass/fail against issue 10's targets under "long_dance" / "passes".
With `--reference-cache CACHE` the same numbers are printed for the first `--seconds` of every
training dance in that preprocessed cache (its first 2 s in the role of the seed), as the
data's own range.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

import rd_jax  # noqa: E402
from rd_jax import motion  # noqa: E402
from rd_jax.bundled import BUNDLED_CLIPS, BUNDLED_MODEL, MUSIC_DIR  # noqa: E402
from rd_jax.data import aist, files, seeds  # noqa: E402
from rd_jax.evaluation import long_dance  # noqa: E402
from rd_jax.generation import inputs  # noqa: E402

NECK = 12  # SMPL joint index


def dance_health(frames: np.ndarray, seed_frames: int, music_beats=None) -> dict:
    """(T, 221 or 219) frames [and the song's (M,) beat frames] -> the numbers of the module
    docstring for frames [seed_frames, T) (the long-dance ones only with `music_beats`)."""
    joints = motion.frames_to_joints(frames[:, :motion.POSE_DIM].astype(np.float64))
    root = frames[:, :3]
    generated = slice(seed_frames, len(frames))
    floor = joints[:seed_frames, :, 1].min()
    start = root[seed_frames - 1, [0, 2]]
    relative = joints - joints[:, :1]
    speed = np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean(axis=1) * motion.FPS  # (T - 1,)
    torso = joints[generated, NECK] - joints[generated, 0]
    tilt = np.degrees(np.arccos(np.clip(torso[:, 1] / np.linalg.norm(torso, axis=1), -1.0, 1.0)))
    health = {"travel_m": float(np.linalg.norm(root[generated][:, [0, 2]] - start, axis=1).max()),
              "root_height_min_m": float(root[generated, 1].min()),
              "root_height_max_m": float(root[generated, 1].max()),
              "sink_below_floor_m": float(max(0.0, floor - joints[generated, :, 1].min())),
              "body_speed_m_s": float(speed[seed_frames - 1:].mean()),
              "seed_body_speed_m_s": float(speed[:seed_frames - 1].mean()),
              "torso_tilt_median_deg": float(np.median(tilt)), "torso_tilt_max_deg": float(tilt.max())}
    if music_beats is not None:
        health["long_dance"] = long_dance.long_dance_measures(joints, music_beats, seed_frames)
        health["passes"] = long_dance.passes(health["long_dance"])
    return health


def print_health(name: str, h: dict):
    print(f"{name:34s} travel {h['travel_m']:6.2f} m, root height [{h['root_height_min_m']:.2f}, "
          f"{h['root_height_max_m']:.2f}] m, sinks {h['sink_below_floor_m']:.2f} m, body speed "
          f"{h['body_speed_m_s']:.2f} m/s (seed {h['seed_body_speed_m_s']:.2f}), torso tilt "
          f"{h['torso_tilt_median_deg']:.0f}/{h['torso_tilt_max_deg']:.0f} deg")
    if "long_dance" in h:
        print("  " + long_dance.format_measures("long-dance measures", h["long_dance"]))


def parse_song(text: str) -> tuple[pathlib.Path, str]:
    path, sep, genre = text.rpartition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected FILE:GENRE, got {text!r}")
    return pathlib.Path(path), aist.parse_style(genre)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=pathlib.Path, default=BUNDLED_MODEL, help="training workdir")
    parser.add_argument("--step", default="best")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--samples", type=int, default=2)
    parser.add_argument("--music", type=parse_song, action="append", default=[], metavar="FILE:GENRE")
    parser.add_argument("--reference-cache", type=pathlib.Path, metavar="CACHE",
                        help="also report the training dances of this preprocessed cache")
    parser.add_argument("--json", type=pathlib.Path, help="also write the numbers here")
    args = parser.parse_args(argv)

    model = rd_jax.load_model(args.model, args.step)
    config = model.config
    songs = [(MUSIC_DIR / clip.file, clip.style) for clip in BUNDLED_CLIPS.values()] + args.music
    styles = [seeds.choose_style(None, path, model.styles, song_style=style).style for path, style in songs]
    report = {"model": str(args.model), "step": model.step, "seconds": args.seconds, "songs": []}
    dances = rd_jax.generate(model, [path for path, _ in songs], seconds=args.seconds, style=styles,
                             samples=args.samples, per_song_batches=True, progress=False)
    num_frames = int(round(args.seconds * motion.FPS))
    for index, ((path, _), style) in enumerate(zip(songs, styles)):
        # capped at the dance's length, so that only frames on a beat count down to 0
        looped = inputs.loop_music(rd_jax.music_features(path), num_frames, "beat_track", num_frames)
        beats = np.flatnonzero(looped.frames_to_next_beat == 0)
        rows = range(index * args.samples, (index + 1) * args.samples)
        health = [dance_health(dances.frames[i, :dances.lengths[i]], config.window, beats) for i in rows]
        report["songs"].append({"music": path.name, "style": style, "dances": health})
        for i, h in enumerate(health):
            print_health(f"{path.name} {style} #{i}", h)
    if args.reference_cache is not None:
        from rd_jax.data.cache import load_cache
        dataset = load_cache(args.reference_cache, beat_cap=config.beat_cap)
        num_frames = int(round(args.seconds * motion.FPS))
        report["reference"] = {}
        for record in dataset.sequences:
            if record.split == "train" and len(record.frames) > config.window + 1:
                h = dance_health(record.frames[:num_frames], config.window)
                report["reference"][record.name] = h
                print_health(record.name, h)
    if args.json is not None:
        files.atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
