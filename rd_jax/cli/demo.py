"""`python -m rd_jax demo`: 30 s of dance to a bundled CC0 clip (or your music) with the bundled model.

    python -m rd_jax demo [--music FILE | --clip NAME] [--style GENRE] [--seconds S] [--out DIR]

rd_jax.demo.make_demo does the work (loop the music to --seconds, dance to it, write every
format, score its BeatAlign); this command parses its flags and prints the dance, the music,
the files and the BeatAlign.
"""
from __future__ import annotations

import pathlib
import time

from rd_jax import demo, motion
from rd_jax.bundled import BUNDLED_CLIPS, BUNDLED_MODEL, DEFAULT_CLIP
from rd_jax.data import aist
from rd_jax.errors import plural
from rd_jax.evaluation.scoring import baseline_text
from rd_jax.generation import options


def add_arguments(parser):
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--music", type=pathlib.Path, metavar="FILE",
                        help="your own song (wav, flac, ogg, mp3), looped or cut to --seconds")
    source.add_argument("--clip", choices=sorted(BUNDLED_CLIPS), default=DEFAULT_CLIP,
                        help=f"bundled CC0 clip (default: {DEFAULT_CLIP}; see rd_jax/assets/music/NOTICE.md)")
    parser.add_argument("--style", metavar="GENRE",
                        help="genre code or name to dance in (default: the clip's style; for --music the "
                             "genre of an AIST++ music id file name such as mBR0.wav; else, or when the model "
                             "has no seeds of it, the model's first style, with a note)")
    parser.add_argument("--seconds", type=float, default=demo.DEFAULT_SECONDS,
                        help=f"length of the dance including the 2 s seed (default: {demo.DEFAULT_SECONDS:g})")
    parser.add_argument("--out", type=pathlib.Path, default=demo.DEFAULT_OUT,
                        help=f"output directory (default: {demo.DEFAULT_OUT})")
    parser.add_argument("--model", type=pathlib.Path, default=BUNDLED_MODEL,
                        help="training workdir of the model (default: the bundled model)")
    parser.add_argument("--step", default="best",
                        help="checkpoint of --model: best (lowest validation loss), latest or a step number")
    options.add_rollout_arguments(parser)


def run(args):
    started = time.perf_counter()
    result = demo.make_demo(args.model, music=args.music, clip=args.clip, style=args.style, seconds=args.seconds,
                            out=args.out, step=args.step, rollout=options.rollout_overrides(args))
    joints, protocol, style = result.joints, result.protocol, result.style
    start, _ = protocol.score_range
    print(f"\ndemo: {len(joints) / motion.FPS:g} s of dance ({plural(len(joints), 'frame')} at {motion.FPS} fps, "
          f"the first {result.seed_frames} the seed) in style {style} "
          f"({aist.GENRE_NAMES[aist.genre_index(style)]})")
    print(f"music: {result.source} ({result.source_seconds:.2f} s, "
          f"{'looped' if result.source_seconds < args.seconds else 'cut'} to {args.seconds:g} s)")
    print(f"model: {args.model}")
    print(f"files in {args.out.resolve()}:")
    for name, path in result.paths.items():
        print(f"  {name:<7} {path.name}")
    print(f"BeatAlign {result.beat_align.score:.3f} over frames [{start}:{len(joints)}] with the {demo.BEAT_PROTOCOL} "
          f"protocol's beat detector (kinematic beats: order-{protocol.beat_order} minima of the root-relative "
          f"joint speed; {plural(int(result.music_beats.sum()), 'beat_track music beat')}; "
          f"sigma {plural(protocol.beat_sigma, 'frame')}); " + baseline_text(result.beat_align))
    print(f"done in {time.perf_counter() - started:.0f} s")
    return 0
