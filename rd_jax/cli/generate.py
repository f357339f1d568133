"""`python -m rd_jax generate`: dances for music files from a trained checkpoint
(rd_jax.api.generate_and_save: rd_jax.api.generate, then rd_jax.api.save, the mp4s drawn
during the rollout).

Per song: music features and beats over the whole track (onsets by default, SPEC §1.4 / §4),
repeated end to end when `--seconds` asks for more than the song; a 40-frame seed; one
batched rollout for all `--samples` (a song at a time, so the files repeat earlier runs bit for
bit); every requested format via rd_jax.export.write_outputs.

Seeds and samples: the model runs without dropout, so samples differ by their seed and
motion style exemplar. Sample i takes
- with `--seed-motion`: the i-th of N evenly spaced 40-frame windows of the clip as its seed;
- without: stored seed i (mod K) of the style, where the style is
  `--style`, else the genre of the song's AIST++ music id (mBR0.wav -> BR) when the model has
  seeds of it, else the model's first style, with a note saying so (the demo's rule too);
and as motion style exemplar (`--motion-exemplar`, default the checkpoint's) the seed itself
(`seed`, the paper) or a window of another training dance of the style (`style_dance`: the
stored exemplar i (mod K) of `--style` for a `--seed-motion`, else the stored seed's own; a
`--seed-motion` without `--style` is its own exemplar).
Output files: `<out>/<song>.<ext>`, or `<out>/<song>_sample<i>.<ext>` for several samples;
frames 0..39 are the seed, frame t is aligned with music time t / 20 s.

Rollout settings (beat source, motion exemplar, the physical constraints, dropout sampling) default to the
checkpoint's `rollout` config (RolloutConfig, SPEC §4 unless its preset says otherwise); the
flags override them.

Every input (checkpoint, style, seed, each song) is checked before anything is generated.
"""
from __future__ import annotations

import pathlib

from rd_jax import api
from rd_jax.data import aist
from rd_jax.errors import plural
from rd_jax.export import FORMATS
from rd_jax.generation import options, planning


def add_arguments(parser):
    parser.add_argument("--checkpoint", required=True, type=pathlib.Path,
                        help="training workdir (holds checkpoints/, config.json, style_seeds.npz)")
    parser.add_argument("--step", default="best",
                        help="which checkpoint: best (lowest validation loss), latest, or a step number")
    parser.add_argument("--music", required=True, nargs="+", type=pathlib.Path, metavar="FILE",
                        help="songs, any format librosa reads (wav, flac, ogg, mp3)")
    parser.add_argument("--seed-motion", type=pathlib.Path, metavar="FILE",
                        help="seed clip: 219-D .npy at 20 fps, AIST++ .pkl or SMPL-skeleton .bvh "
                             "(at least 40 frames at 20 fps); default: a stored seed of the style")
    parser.add_argument("--style", metavar="GENRE",
                        help=f"genre code ({' '.join(aist.GENRES)}) or name; default: the genre of "
                             "each song's AIST++ music id file name (mBR0.wav -> BR) when the model has it, "
                             "else the model's first style (with a note)")
    parser.add_argument("--seconds", type=float,
                        help="length of each dance including the 2 s seed (default: the song's "
                             "length; a longer dance loops the music)")
    parser.add_argument("--samples", type=int, default=1, help="dances per song, generated in one batch")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("generated"), help="output directory")
    parser.add_argument("--formats", default=",".join(FORMATS),
                        help=f"comma-separated subset of {','.join(FORMATS)} (default: all)")
    options.add_rollout_arguments(parser)


def run(args):
    planning.check_request(samples=args.samples, seconds=args.seconds)
    style = None if args.style is None else aist.parse_style(args.style)
    _, formats = api.check_save(args.out, [part.strip() for part in args.formats.split(",") if part.strip()])
    model = api.load_model(args.checkpoint, args.step)
    rollout = options.apply_rollout_overrides(model.rollout, model.config, options.rollout_overrides(args))
    dances, _ = api.generate_and_save(model, args.music, args.out, formats, seconds=args.seconds, style=style,
                                      seed_motion=args.seed_motion, samples=args.samples, rollout_config=rollout,
                                      per_song_batches=True)
    print(f"{plural(len(dances.names), 'dance')} of {plural(len(args.music), 'song')} -> {args.out}")
    return 0
