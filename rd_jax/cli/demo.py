"""`python -m rd_jax demo`: 30 s of dance to a bundled CC0 clip (or your music) with the bundled model.

    python -m rd_jax demo [--music FILE | --clip NAME] [--style GENRE] [--seconds S] [--out DIR]

1. The music (by default the bundled clip `amen`, rd_jax/assets/music/) is checked, then
   looped or cut to `--seconds` and written as a WAV in a temporary folder, so the model's
   conditioning, the mp4's soundtrack and the BeatAlign music beats all come from that one
   audio signal.
2. rd_jax.api.generate dances to it with the bundled model (rd_jax/assets/bundled_model/, a
   training workdir; `--model` takes any other) from the stored seed of the style, and
   rd_jax.api.save writes `<out>/<music name>.{pkl,npy,bvh,mp4}` and `<out>/<music name>_joints.npy`.
3. The BeatAlign of the generated frames (all frames after the 2 s seed) is computed from the
   dance's joints with the robustdancer protocol's beat detector (SPEC §5: kinematic beats =
   order-3 minima of the root-relative joint speed, music beats from beat_track, sigma 1 frame)
   and printed with the list of files.

Nothing is written before the music, the style and the model have been checked.
"""
from __future__ import annotations

import pathlib
import tempfile
import time
from typing import NamedTuple

import numpy as np

from rd_jax import api, motion
from rd_jax.cli.generate import add_rollout_arguments, rollout_settings, song_styles
from rd_jax.bundled import BUNDLED_CLIPS, BUNDLED_MODEL, DEFAULT_CLIP, MUSIC_DIR
from rd_jax.data import aist, music
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import inputs as evaluation_inputs, protocols
from rd_jax.evaluation.scoring import baseline_text, beat_align, beat_align_with_baseline
from rd_jax.export import FORMATS

DEFAULT_SECONDS = 30.0
DEFAULT_OUT = pathlib.Path("demo_output")
BEAT_PROTOCOL = "robustdancer"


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
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS,
                        help=f"length of the dance including the 2 s seed (default: {DEFAULT_SECONDS:g})")
    parser.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    parser.add_argument("--model", type=pathlib.Path, default=BUNDLED_MODEL,
                        help="training workdir of the model (default: the bundled model)")
    parser.add_argument("--step", default="best",
                        help="checkpoint of --model: best (lowest validation loss), latest or a step number")
    add_rollout_arguments(parser)


def generated_beat_align(joints: np.ndarray, music_beats: np.ndarray, seed_frames: int):
    """BeatAlign of (T, 24, 3) joints at 20 fps against (T,) music beats over frames
    [seed_frames, T), with the robustdancer protocol's detector -> (score, that protocol)."""
    protocol = protocols.get_protocol(BEAT_PROTOCOL).with_crop(seed_frames, frames=None)
    return beat_align(protocol, joints, music_beats), protocol


class DemoResult(NamedTuple):
    paths: dict                # format -> written file
    joints: np.ndarray         # (T, 24, 3) FK joints of the dance, seed first
    music_beats: np.ndarray    # (T,) bool beat_track beats of the looped music
    seed_frames: int
    style: str
    source: pathlib.Path
    source_seconds: float


def make_demo(args, formats=FORMATS) -> DemoResult:
    """Steps 1-2 of the module docstring, writing `formats`; returns what step 3 scores."""
    if not args.model.is_dir():
        where = "the bundled model is missing" if args.model == BUNDLED_MODEL else "no such directory"
        raise UserError(f"{args.model}: {where}; pass --model with a training workdir")
    model = api.load_model(args.model, args.step)
    seed_frames = model.config.window
    if not np.isfinite(args.seconds) or round(args.seconds * motion.FPS) <= seed_frames:
        raise UserError(f"--seconds must be longer than the {seed_frames / motion.FPS:g} s seed, "
                        f"got {args.seconds:g}")
    source = args.music if args.music is not None else MUSIC_DIR / BUNDLED_CLIPS[args.clip].file
    clip_style = BUNDLED_CLIPS[args.clip].style if args.music is None else None
    (style,) = song_styles(model, [source], args.style, clip_style)
    settings = rollout_settings(args, model)
    api.check_save(args.out, formats)

    with tempfile.TemporaryDirectory(prefix="rd_jax_demo_") as folder:
        looped, source_seconds = music.write_looped_audio(source, args.seconds, folder)
        dances = api.generate(model, looped, seconds=args.seconds, style=style, rollout_config=settings)
        (paths,) = api.save(dances, args.out, formats)
        joints = dances.joints[0, :dances.lengths[0]]
        music_beats = evaluation_inputs.audio_beats(looped, motion.FPS, music.start_bpm_for(source))[:len(joints)]
    return DemoResult(paths, joints, music_beats, seed_frames, style, source, source_seconds)


def run(args):
    started = time.perf_counter()
    demo = make_demo(args)
    joints, music_beats, paths, style, seed_frames = demo.joints, demo.music_beats, demo.paths, demo.style, demo.seed_frames
    source, source_seconds = demo.source, demo.source_seconds
    score, protocol = generated_beat_align(joints, music_beats, seed_frames)

    start, _ = protocol.score_range
    print(f"\ndemo: {len(joints) / motion.FPS:g} s of dance ({plural(len(joints), 'frame')} at {motion.FPS} fps, "
          f"the first {seed_frames} the seed) in style {style} "
          f"({aist.GENRE_NAMES[aist.genre_index(style)]})")
    print(f"music: {source} ({source_seconds:.2f} s, "
          f"{'looped' if source_seconds < args.seconds else 'cut'} to {args.seconds:g} s)")
    print(f"model: {args.model}")
    print(f"files in {args.out.resolve()}:")
    for name, path in paths.items():
        print(f"  {name:<7} {path.name}")
    print(f"BeatAlign {score:.3f} over frames [{start}:{len(joints)}] with the {BEAT_PROTOCOL} protocol's "
          f"beat detector (kinematic beats: order-{protocol.beat_order} minima of the root-relative joint "
          f"speed; {plural(int(music_beats.sum()), 'beat_track music beat')}; "
          f"sigma {plural(protocol.beat_sigma, 'frame')}); "
          + baseline_text(beat_align_with_baseline(protocol, joints, music_beats)))
    print(f"done in {time.perf_counter() - started:.0f} s")
    return 0
