"""`python -m rd_jax generate`: dances for music files from a trained checkpoint
(rd_jax.api.generate, then rd_jax.api.save).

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

import argparse
import dataclasses
import pathlib
import sys

from rd_jax import api
from rd_jax.data import aist, music
from rd_jax.errors import UserError, plural
from rd_jax.export import FORMATS, output_paths
from rd_jax.rollout_config import MOTION_EXEMPLARS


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
    add_rollout_arguments(parser)


def add_rollout_arguments(parser):
    """--beats, --ground / --plant-feet / --plant-floor-feet / --dropout-sampling (each with a --no- form),
    --sampling-dropout RATE, --upright DEG, --joint-limits SIGMAS, --latent-candidates N and --motion-exemplar:
    RolloutConfig fields, default the checkpoint's."""
    parser.add_argument("--beats", choices=music.BEAT_SOURCES,
                        help="music events driving the beat context (default: the checkpoint's rollout "
                             "config; onset, as the paper, unless its preset says otherwise)")
    for name, text in (("ground", "keep the lowest joint on the seed's floor at every step"),
                       ("plant-feet", "stop a foot with predicted contact from sliding at every step"),
                       ("plant-floor-feet", "stop a foot on the floor (within 3 cm) from sliding at every step"),
                       ("dropout-sampling", "sample with dropout on (a stochastic rollout)")):
        parser.add_argument(f"--{name}", action=argparse.BooleanOptionalAction, default=None,
                            help=f"{text} (default: the checkpoint's rollout config)")
    parser.add_argument("--sampling-dropout", type=float, metavar="RATE",
                        help="dropout rate of --dropout-sampling, 0 = the model's training rate "
                             "(default: the checkpoint's rollout config)")
    parser.add_argument("--joint-limits", type=float, metavar="SIGMAS",
                        help="keep every joint within SIGMAS spreads of its training mean rotation at every "
                             "step, 0 = off (default: the checkpoint's rollout config)")
    parser.add_argument("--upright", type=float, metavar="DEG",
                        help="turn a torso leaning more than DEG from vertical back to DEG at every step, "
                             "0 = off (default: the checkpoint's rollout config)")
    parser.add_argument("--motion-exemplar", choices=MOTION_EXEMPLARS,
                        help="motion style exemplar of each dance: seed (its seed clip, as the paper) or "
                             "style_dance (a window of another training dance of its style; a --seed-motion "
                             "without --style is its own exemplar either way) (default: the checkpoint's "
                             "rollout config)")
    parser.add_argument("--latent-candidates", type=int, metavar="N",
                        help="for a model with a latent: try N latent draws at each draw and hold the one "
                             "whose predicted frames slow down most on the beats, 1 = off (default: the "
                             "checkpoint's rollout config)")


def rollout_settings(args, model: api.Model):
    """The model's RolloutConfig with the flags that were given applied."""
    given = {"beat_source": args.beats, "ground": args.ground, "plant_feet": args.plant_feet,
             "plant_floor_feet": args.plant_floor_feet,
             "dropout_sampling": args.dropout_sampling, "upright_deg": args.upright,
             "joint_limit_sigmas": args.joint_limits, "sampling_dropout": args.sampling_dropout,
             "latent_candidates": args.latent_candidates, "motion_exemplar": args.motion_exemplar}
    try:
        settings = dataclasses.replace(model.rollout, **{k: v for k, v in given.items() if v is not None})
        settings.check_model(model.config)
    except ValueError as error:
        raise UserError(str(error)) from None
    return settings


def parse_formats(text: str) -> tuple[str, ...]:
    formats = tuple(part.strip() for part in text.split(",") if part.strip())
    if not formats:
        raise UserError("--formats is empty")
    output_paths("dance", formats)  # ExportError (a UserError) for unknown names
    return formats


def song_styles(model: api.Model, songs, style, song_style=None) -> list[str]:
    """The style of each song (rd_jax.api.choose_style), printing its note as one line."""
    choices = [api.choose_style(model, song, style, song_style) for song in songs]
    for choice in choices:
        if choice.note:
            print(f"note: {choice.note}", file=sys.stderr)
    return [choice.style for choice in choices]


def run(args):
    if args.samples < 1:
        raise UserError(f"--samples must be at least 1, got {args.samples}")
    if args.seconds is not None and not args.seconds > 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    style = None if args.style is None else aist.parse_style(args.style)
    formats = parse_formats(args.formats)
    api.check_save(args.out, formats)
    model = api.load_model(args.checkpoint, args.step)
    if args.seed_motion is None:
        style = song_styles(model, args.music, style)
    dances = api.generate(model, args.music, seconds=args.seconds, style=style, seed_motion=args.seed_motion,
                          samples=args.samples, rollout_config=rollout_settings(args, model),
                          per_song_batches=True)
    api.save(dances, args.out, formats)
    print(f"{plural(len(dances.names), 'dance')} of {plural(len(args.music), 'song')} -> {args.out}")
    return 0
