"""Does the main job hold up over a whole song? `demo --music SONG --seconds N`, then every
long-dance measure (rd_jax.evaluation.long_dance) with its pass/fail against issue 10's targets.

    .venv/bin/python experiments/long_dance.py --music SONG[:GENRE] [--music ...] [--seconds 288]
        [--model WORKDIR] [--out runs/long_dance] [--video] [--json OUT.json]
        [--beats onset|beat_track] [--[no-]ground] [--[no-]plant-feet] [--[no-]plant-floor-feet] [--[no-]dropout-sampling]

For each song the demo's own code (rd_jax.demo.make_demo) loops or cuts it to --seconds,
generates with the model (default: the bundled one) in the demo's style choice (GENRE, else
the music id's genre, else the model's first style) and computes the beat_track beats of the
looped audio (the rollout flags are the demo's, default the model's rollout config);
`--video` also writes the mp4 (slower), otherwise only the joints file. Prints
one line per song and writes all numbers to --json.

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
import json
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # run from anywhere

from rd_jax import demo  # noqa: E402
from rd_jax.bundled import BUNDLED_MODEL  # noqa: E402
from rd_jax.data.files import atomic_write_json  # noqa: E402
from rd_jax.evaluation import long_dance  # noqa: E402
from rd_jax.generation import options  # noqa: E402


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


def measure_song(model: pathlib.Path, path: pathlib.Path, genre, seconds: float, out: pathlib.Path,
                 video: bool, rollout=None, step: str = "latest") -> dict:
    """The demo on one song (rollout: {RolloutConfig field: value} of the rollout flags given,
    None = the model's defaults) -> the song's measures and pass/fail."""
    result = demo.make_demo(model, music=path, style=genre or None, seconds=seconds, out=out, step=step,
                            rollout=rollout, formats=("joints", "mp4") if video else ("joints",))
    measures = long_dance.long_dance_measures(result.joints, np.flatnonzero(result.music_beats))
    return {"music": str(path), "style": result.style, "files": {k: str(v) for k, v in result.paths.items()},
            "measures": measures, "passes": long_dance.passes(measures)}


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
    options.add_rollout_arguments(parser)
    parser.add_argument("--mix", nargs="+", type=pathlib.Path, metavar=("OUT", "IN"),
                        help="only write OUT.wav as the sum of the IN tracks and exit")
    args = parser.parse_args(argv)
    if args.mix:
        print(mix_tracks(args.mix[0], args.mix[1:]))
        return 0
    if not args.music:
        parser.error("--music is required")
    rollout = options.rollout_overrides(args)
    flags = {flag: getattr(args, flag) for flag in options.ROLLOUT_FLAGS if getattr(args, flag) is not None}
    report = {"model": str(args.model), "step": args.step, "seconds": args.seconds, "rollout_flags": flags,
              "targets": long_dance.TARGETS, "songs": []}
    for text in args.music:
        path, genre = parse_song(text)
        song = measure_song(args.model, path, genre, args.seconds, args.out, args.video, rollout, args.step)
        report["songs"].append(song)
        print(long_dance.format_measures(f"{path.name} ({song['style']})", song["measures"]), flush=True)
    if args.json is not None:
        atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
