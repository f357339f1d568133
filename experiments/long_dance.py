"""Does the main job hold up over a whole song, and does the model hold it up on its own?
`demo --music SONG --seconds N` twice per song: with the model's stored rollout defaults and
with every correction off; every long-dance measure (rd_jax.evaluation.long_dance) of both side
by side with the style's data numbers, and issue 27's targets (long_dance.ROBUST_TARGETS).

    .venv/bin/python experiments/long_dance.py --music SONG[:GENRE] [--music ...] [--seconds 288]
        [--model WORKDIR] [--out runs/long_dance] [--video] [--json OUT.json]
        [--reference-cache CACHE [--reference-splits train,val,test]] [--write-data-measures [PATH]]
        [--defaults-only] [--beats onset|beat_track] [--[no-]ground] [--[no-]plant-feet]
        [--[no-]plant-floor-feet] [--[no-]dropout-sampling] [--upright DEG] [--joint-limits SIGMAS]
        [--latent-candidates N] [...the other rollout flags]

For each song the demo's own code (rd_jax.demo.make_demo) loops or cuts it to --seconds,
generates with the model (default: the bundled one) in the demo's style choice (GENRE, else
the music id's genre, else the model's first style) and gives the protocol's beat_track beats
of the looped audio; the same looped audio is beat-tracked a second time with librosa's default
`beat_track` at 22050 Hz (rd_jax.data.music.librosa_default_beats). The first dance uses the
rollout flags given over the model's rollout config ("defaults"), the second the same with
every correction off (ALL_OFF: no upright clamp, no joint limits, one latent draw, no floor,
no foot planting) into --out/all_off/; `--defaults-only` skips it. `--video` also writes the
mp4s (slower), otherwise only the joints files.

The style's data numbers (long_dance.style_data_measures: its dances' tilt median max, body
speed median, pose spread median) come from `--reference-cache CACHE` (every split unless
`--reference-splits`), else from the model's data_measures.json (long_dance.DATA_MEASURES_FILE)
when it has one; without either, the style-relative targets are not checked.
`--write-data-measures [PATH]` stores the reference cache's numbers as that JSON (default:
beside --model) and, without --music, exits.

Prints a small table per song (measure: defaults, all off, data, target, each checked cell ok or
FAIL) and writes all numbers to --json: per song "measures"/"passes" (the defaults' dance and
issue 10's targets, long_dance.passes, as before), "all_off" (its files and measures), "data"
(the style's numbers) and "targets" (long_dance.robust_passes of the three).

Real songs used for issue 10 (not shipped with the project; fetch them with Debian's own
tools, `apt-get download PACKAGE && dpkg-deb -x PACKAGE_*.deb x/`):
- fretsonfire-songs-sectoid 1.dfsg-3.1: "Feelings" by Sectoid (Carlos Viola Iborra), rock,
  288.0 s, MIT-style licence (the package's copyright file):
  x/usr/share/games/fretsonfire/data/songs/sectoid/Feelings/{song,guitar}.ogg;
- fretsonfire-songs-muldjord 2.dfsg-2.1: "Internal Degeneration" by Muldjord (El Senator),
  metal, 223.6 s, CC BY-SA 3.0: .../songs/muldjord/internal_degeneration/{song,guitar}.ogg;
- warzone2100-music 4.3.3-3: "Track 3" of the original soundtrack by Martin Severn,
  electronic, 299.1 s, GPL-2+: x/usr/share/games/warzone2100/music/albums/original_soundtrack/track3.opus;
- warzone2100-music 4.3.3-3: "Undisclosed Location" by LupusMechanicus, electronic,
  361.5 s, GPL-2+: x/usr/share/games/warzone2100/music/albums/aftermath_soundtrack/track19.opus;
- fretsonfire-songs-muldjord 2.dfsg-2.1: "Armygeddon" by Muldjord, metal, 197.6 s, CC BY-SA 3.0:
  .../songs/muldjord/armygeddon/{song,guitar}.ogg;
- fretsonfire-songs-sectoid 1.dfsg-3.1: "War of Freedom" by Sectoid, rock, 174.9 s, MIT-style
  licence: .../songs/sectoid/War of freedom/{song,guitar}.ogg;
- fretsonfire-songs-sectoid 1.dfsg-3.1: "Metal Madness" by Sectoid, rock, 143.7 s, MIT-style
  licence: .../songs/sectoid/Metal madness/{song,guitar}.ogg;
- fretsonfire-songs-muldjord 2.dfsg-2.1: "Chaos God" by Muldjord, metal, 183.5 s, CC BY-SA 3.0:
  .../songs/muldjord/chaos_god/{song,guitar}.ogg.
A Frets on Fire song is a backing track (song.ogg) plus the guitar (guitar.ogg): the full
song is their sum (`mix_tracks` below; `--mix OUT.wav IN1 IN2 ...` writes it).
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

from rd_jax import demo  # noqa: E402
from rd_jax.bundled import BUNDLED_MODEL  # noqa: E402
from rd_jax.data import music  # noqa: E402
from rd_jax.data.files import atomic_write_json  # noqa: E402
from rd_jax.evaluation import long_dance  # noqa: E402
from rd_jax.generation import options  # noqa: E402

# every rollout correction off (RolloutConfig fields): what the model does on its own
ALL_OFF = {"upright_deg": 0.0, "joint_limit_sigmas": 0.0, "latent_candidates": 1, "ground": False,
           "plant_feet": False, "plant_floor_feet": False}
ALL_OFF_FOLDER = "all_off"


def mix_tracks(out: pathlib.Path, tracks) -> pathlib.Path:
    """Sum audio files (same rate) into one WAV at `out`, peak-normalised to 0.99 if it clips."""
    import soundfile

    parts, rate = [], None
    for track in tracks:
        samples, rate = soundfile.read(track, always_2d=True)
        parts.append(samples)
    length = max(len(p) for p in parts)
    mixed = sum(np.pad(p, ((0, length - len(p)), (0, 0))) for p in parts)
    mixed /= max(1.0, np.abs(mixed).max() / 0.99)
    soundfile.write(out, mixed, rate)
    return out


def parse_song(text: str):
    path, sep, genre = text.rpartition(":")
    return (pathlib.Path(path), genre) if sep and len(genre) <= 12 and "/" not in genre else (pathlib.Path(text), None)


def looped_librosa_beats(path: pathlib.Path, seconds: float) -> np.ndarray:
    """librosa's default beat_track beats (20 fps frames) of the song looped or cut to
    `seconds` as the demo loops it (rd_jax.data.music.write_looped_audio)."""
    with tempfile.TemporaryDirectory(prefix="rd_jax_long_dance_") as folder:
        looped, _ = music.write_looped_audio(path, seconds, folder)
        return music.librosa_default_beats(looped)


def measure_song(model: pathlib.Path, path: pathlib.Path, genre, seconds: float, out: pathlib.Path,
                 video: bool, rollout=None, step: str = "latest", second_beats=None) -> dict:
    """The demo on one song (rollout: {RolloutConfig field: value} of the rollout flags given,
    None = the model's defaults; second_beats: the song's beats from a second detector) -> the
    song's measures and pass/fail against issue 10's targets."""
    result = demo.make_demo(model, music=path, style=genre or None, seconds=seconds, out=out, step=step,
                            rollout=rollout, formats=("joints", "mp4") if video else ("joints",))
    measures = long_dance.long_dance_measures(result.joints, np.flatnonzero(result.music_beats),
                                              seed_frames=result.seed_frames, second_beats=second_beats)
    return {"music": str(path), "style": result.style, "files": {k: str(v) for k, v in result.paths.items()},
            "measures": measures, "passes": long_dance.passes(measures)}


def reference_data(args, parser) -> dict | None:
    """The style data numbers' payload (long_dance.cache_data_measures / read_data_measures):
    from --reference-cache, else the model's data_measures.json, else None."""
    splits = None if args.reference_splits is None else [s for s in args.reference_splits.split(",") if s]
    if args.reference_cache is not None:
        return long_dance.cache_data_measures(args.reference_cache, splits)
    if args.reference_splits is not None:
        parser.error("--reference-splits needs --reference-cache")
    stored = args.model / long_dance.DATA_MEASURES_FILE
    if stored.is_file():
        return dict(long_dance.read_data_measures(stored), source=str(stored))
    return None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--music", action="append", default=[], metavar="SONG[:GENRE]")
    parser.add_argument("--seconds", type=float, default=288.0)
    parser.add_argument("--model", type=pathlib.Path, default=BUNDLED_MODEL)
    parser.add_argument("--step", default="latest",
                        help="checkpoint of --model (default latest: the one a bundle is made of)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/long_dance"))
    parser.add_argument("--video", action="store_true", help="also write the mp4")
    parser.add_argument("--json", type=pathlib.Path)
    parser.add_argument("--defaults-only", action="store_true",
                        help="only the dance with the rollout defaults, not the one with every correction off")
    parser.add_argument("--reference-cache", type=pathlib.Path, metavar="CACHE",
                        help="preprocessed cache whose dances give each style's data numbers (default: the "
                             f"model's {long_dance.DATA_MEASURES_FILE} if it has one)")
    parser.add_argument("--reference-splits", metavar="SPLITS",
                        help="comma-separated splits of --reference-cache to measure (default: every split)")
    parser.add_argument("--write-data-measures", nargs="?", type=pathlib.Path, const=True, metavar="PATH",
                        help=f"write --reference-cache's numbers to PATH (default: --model's "
                             f"{long_dance.DATA_MEASURES_FILE}); without --music, only that")
    options.add_rollout_arguments(parser)
    parser.add_argument("--mix", nargs="+", type=pathlib.Path, metavar=("OUT", "IN"),
                        help="only write OUT.wav as the sum of the IN tracks and exit")
    args = parser.parse_args(argv)
    if args.mix:
        print(mix_tracks(args.mix[0], args.mix[1:]))
        return 0
    if args.write_data_measures is not None and args.reference_cache is None:
        parser.error("--write-data-measures needs --reference-cache")
    if not args.music and args.write_data_measures is None:
        parser.error("--music is required")
    data = reference_data(args, parser)
    if args.write_data_measures is not None:
        target = (args.model / long_dance.DATA_MEASURES_FILE if args.write_data_measures is True
                  else args.write_data_measures)
        print(f"style data numbers of {args.reference_cache} -> {long_dance.write_data_measures(target, data)}")
        if not args.music:
            return 0
    rollout = options.rollout_overrides(args)
    flags = {flag: getattr(args, flag) for flag in options.ROLLOUT_FLAGS if getattr(args, flag) is not None}
    report = {"model": str(args.model), "step": args.step, "seconds": args.seconds, "rollout_flags": flags,
              "targets": long_dance.TARGETS, "robust_targets": long_dance.ROBUST_TARGETS,
              "all_off_rollout": None if args.defaults_only else ALL_OFF, "data_measures": data, "songs": []}
    styles = (data or {}).get("styles", {})
    for text in args.music:
        path, genre = parse_song(text)
        second = looped_librosa_beats(path, args.seconds)
        song = measure_song(args.model, path, genre, args.seconds, args.out, args.video, rollout, args.step, second)
        off = None
        if not args.defaults_only:
            off = measure_song(args.model, path, genre, args.seconds, args.out / ALL_OFF_FOLDER, args.video,
                               {**rollout, **ALL_OFF}, args.step, second)
            song["all_off"] = {"files": off["files"], "measures": off["measures"]}
            off = off["measures"]
        song["data"] = styles.get(song["style"])
        song["targets"] = long_dance.robust_passes(song["measures"], song["data"], off)
        report["songs"].append(song)
        print(long_dance.format_side_by_side(f"{path.name} ({song['style']}, {args.seconds:g} s)", song["measures"],
                                             off, song["style"], song["data"], song["targets"]), flush=True)
    if args.json is not None:
        atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
