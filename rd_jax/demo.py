"""`python -m rd_jax demo`: 30 s of dance to a bundled CC0 clip (or your music) with the bundled model.

    python -m rd_jax demo [--music FILE | --clip NAME] [--style GENRE] [--seconds S] [--out DIR]

1. The music (by default the bundled clip `amen`, rd_jax/assets/music/) is checked, then
   looped or cut to `--seconds` and written as a WAV in a temporary folder, so the model's
   conditioning, the mp4's soundtrack and the BeatAlign music beats all come from that one
   audio signal.
2. `generate` runs on it with the bundled model (rd_jax/assets/bundled_model/, a training
   workdir; `--model` takes any other) from the stored seed of the style and writes
   `<out>/<music name>.{pkl,npy,bvh,mp4}` and `<out>/<music name>_joints.npy`.
3. The BeatAlign of the generated frames (all frames after the 2 s seed) is computed from the
   written joints with the robustdancer protocol's beat detector (SPEC §5: kinematic beats =
   order-3 minima of the root-relative joint speed, music beats from beat_track, sigma 1 frame)
   and printed with the list of files.

Nothing is written before the music, the style and the model have been checked.
"""
from __future__ import annotations

import argparse
import pathlib
import tempfile
import time
import warnings
from typing import NamedTuple

import numpy as np

from rd_jax import motion
from rd_jax.cli import UserError
from rd_jax.data import aist, music
from rd_jax.evaluation import inputs as evaluation_inputs, protocols
from rd_jax.evaluation.cli import beat_align
from rd_jax.export import FORMATS, output_paths
from rd_jax.generation import generate, seeds
from rd_jax.generation.inputs import MIN_SEED_FRAMES

ASSETS = pathlib.Path(__file__).resolve().parent / "assets"
BUNDLED_MODEL = ASSETS / "bundled_model"
MUSIC_DIR = ASSETS / "music"
DEFAULT_SECONDS = 30.0
DEFAULT_OUT = pathlib.Path("demo_output")
BEAT_PROTOCOL = "robustdancer"


class Clip(NamedTuple):
    file: str   # in MUSIC_DIR
    style: str  # genre code it is danced in unless --style says otherwise


# The style of each clip: the genre whose music it sounds most like (amen break -> breaking).
BUNDLED_CLIPS = {
    "amen": Clip("loop_amen_full.flac", "BR"),
    "tabla": Clip("loop_tabla.flac", "PO"),
    "safari": Clip("loop_safari.flac", "HO"),
}
DEFAULT_CLIP = "amen"


def add_arguments(parser):
    source = parser.add_mutually_exclusive_group()
    source.add_argument("--music", type=pathlib.Path, metavar="FILE",
                        help="your own song (wav, flac, ogg, mp3), looped or cut to --seconds")
    source.add_argument("--clip", choices=sorted(BUNDLED_CLIPS), default=DEFAULT_CLIP,
                        help=f"bundled CC0 clip (default: {DEFAULT_CLIP}; see rd_jax/assets/music/NOTICE.md)")
    parser.add_argument("--style", metavar="GENRE",
                        help="genre code or name to dance in (default: the clip's style; for --music the "
                             "genre of an AIST++ music id file name, else the model's first style)")
    parser.add_argument("--seconds", type=float, default=DEFAULT_SECONDS,
                        help=f"length of the dance including the 2 s seed (default: {DEFAULT_SECONDS:g})")
    parser.add_argument("--out", type=pathlib.Path, default=DEFAULT_OUT,
                        help=f"output directory (default: {DEFAULT_OUT})")
    parser.add_argument("--model", type=pathlib.Path, default=BUNDLED_MODEL,
                        help="training workdir of the model (default: the bundled model)")
    parser.add_argument("--step", default="best",
                        help="checkpoint of --model: best (lowest validation loss), latest or a step number")
    parser.add_argument("--beats", choices=music.BEAT_SOURCES,
                        help="music events driving the beat context (default: the model's rollout config)")
    generate.add_rollout_arguments(parser)


def choose_style(requested: str | None, preferred: str | None, available: list[str]) -> str:
    """The genre to dance in: `requested` (--style) as given, else `preferred` when the model
    has stored seeds of it, else the model's first genre."""
    if requested is not None:
        return generate.parse_style(requested)
    return preferred if preferred in available else available[0]


def read_native_audio(path) -> tuple[np.ndarray, int]:
    """A music file at its own rate and channel count -> (samples (C, N) float32, rate)."""
    import librosa

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="PySoundFile failed")
        warnings.filterwarnings("ignore", category=FutureWarning)
        samples, rate = librosa.load(path, sr=None, mono=False)
    return np.atleast_2d(samples).astype(np.float32), int(rate)


def loop_to_length(samples: np.ndarray, num_samples: int) -> np.ndarray:
    """(C, N) audio repeated end to end and cut to (C, num_samples)."""
    repeats = -(-num_samples // samples.shape[1])
    return np.tile(samples, (1, repeats))[:, :num_samples]


def write_demo_music(source, seconds: float, folder) -> tuple[pathlib.Path, float]:
    """Loop or cut `source` to `seconds` and write it as `<folder>/<source name>.wav` (float WAV
    at the source's rate and channels) -> (that path, the source's duration in seconds).

    Raises UserError naming `source` when it is missing, undecodable, empty, silent or too
    short (rd_jax.data.music.load_audio's checks).
    """
    import soundfile

    source = pathlib.Path(source)
    music.load_audio(source)  # every check, with errors that name the user's file
    samples, rate = read_native_audio(source)
    looped = loop_to_length(samples, int(np.ceil(seconds * rate)))
    path = pathlib.Path(folder) / f"{source.stem}.wav"
    soundfile.write(path, looped.T, rate, subtype="FLOAT")
    return path, samples.shape[1] / rate


def music_beat_onehot(path, num_frames: int, start_bpm: float | None) -> np.ndarray:
    """(num_frames,) bool music beats at 20 fps: librosa beat_track as the robustdancer protocol
    runs it (sr 10240, hop 512, tightness 100, start_bpm from the music id or 120)."""
    samples, _ = music.load_audio(path)
    frames = music.beat_track_frames(samples, start_bpm=start_bpm)
    return evaluation_inputs.beat_frames_to_onehot(frames, num_frames)


def generated_beat_align(joints: np.ndarray, music_beats: np.ndarray) -> tuple[float, protocols.Protocol]:
    """BeatAlign of (T, 24, 3) joints at 20 fps against (T,) music beats over frames [40, T),
    with the robustdancer protocol's detector -> (score, the protocol with that crop)."""
    protocol = protocols.get_protocol(BEAT_PROTOCOL).with_crop(frames=None)
    return beat_align(protocol, joints, music_beats), protocol


def check_arguments(args):
    if not np.isfinite(args.seconds) or round(args.seconds * motion.FPS) <= MIN_SEED_FRAMES:
        raise UserError(f"--seconds must be longer than the {MIN_SEED_FRAMES / motion.FPS:g} s seed, "
                        f"got {args.seconds:g}")
    if not args.model.is_dir():
        where = "the bundled model is missing" if args.model == BUNDLED_MODEL else "no such directory"
        raise UserError(f"{args.model}: {where}; pass --model with a training workdir")


def rollout_flags(args) -> list[str]:
    """The demo's --beats / --upright / --[no-]ground / ... flags as generate arguments (only
    those given)."""
    flags = [] if args.beats is None else ["--beats", args.beats]
    for name, value in (("--upright", args.upright), ("--joint-limits", args.joint_limits),
                        ("--sampling-dropout", args.sampling_dropout)):
        if value is not None:
            flags += [name, repr(value)]
    for name in ("ground", "plant_feet", "dropout_sampling"):
        value = getattr(args, name)
        if value is not None:
            flags.append(f"--{'' if value else 'no-'}{name.replace('_', '-')}")
    return flags


class DemoResult(NamedTuple):
    paths: dict                # format -> written file
    joints: np.ndarray         # (T, 24, 3) FK joints of the dance, seed first
    music_beats: np.ndarray    # (T,) bool beat_track beats of the looped music
    style: str
    source: pathlib.Path
    source_seconds: float


def make_demo(args, formats=FORMATS) -> DemoResult:
    """Steps 1-2 of the module docstring with `formats` written; returns what step 3 scores."""
    check_arguments(args)
    source = args.music if args.music is not None else MUSIC_DIR / BUNDLED_CLIPS[args.clip].file
    stored = seeds.load_style_seeds(args.model / seeds.STYLE_SEEDS_FILE)
    preferred = BUNDLED_CLIPS[args.clip].style if args.music is None else generate.song_style(source, None)
    style = choose_style(args.style, preferred, stored.genres)
    stored.for_genre(style)  # UserError when the model has no seed of a requested style
    formats = tuple(dict.fromkeys(("joints",) + tuple(formats)))

    with tempfile.TemporaryDirectory(prefix="rd_jax_demo_") as folder:
        looped, source_seconds = write_demo_music(source, args.seconds, folder)
        generate_parser = argparse.ArgumentParser()
        generate.add_arguments(generate_parser)
        generate.run(generate_parser.parse_args([
            "--checkpoint", str(args.model), "--step", str(args.step), "--music", str(looped), "--style", style,
            "--seconds", repr(args.seconds), "--out", str(args.out), "--formats", ",".join(formats),
            *rollout_flags(args)]))
        paths = output_paths(args.out / looped.stem, formats)
        joints = np.load(paths["joints"])
        music_beats = music_beat_onehot(looped, len(joints), music.start_bpm_for(source))
    return DemoResult(paths, joints, music_beats, style, source, source_seconds)


def run(args):
    started = time.perf_counter()
    demo = make_demo(args)
    joints, music_beats, paths = demo.joints, demo.music_beats, demo.paths
    score, protocol = generated_beat_align(joints, music_beats)

    start, _ = protocol.score_range
    print(f"\ndemo: {len(joints) / motion.FPS:g} s of dance ({len(joints)} frames at {motion.FPS} fps, "
          f"the first {MIN_SEED_FRAMES} the seed) in style {demo.style} "
          f"({aist.GENRE_NAMES[aist.genre_index(demo.style)]})")
    print(f"music: {demo.source} ({demo.source_seconds:.2f} s, "
          f"{'looped' if demo.source_seconds < args.seconds else 'cut'} to {args.seconds:g} s)")
    print(f"model: {args.model}")
    print(f"files in {args.out.resolve()}:")
    for name, path in paths.items():
        print(f"  {name:<7} {path.name}")
    print(f"BeatAlign {score:.3f} over frames [{start}:{len(joints)}] with the {BEAT_PROTOCOL} protocol's "
          f"beat detector (kinematic beats: order-{protocol.beat_order} minima of the root-relative joint "
          f"speed; {int(music_beats.sum())} beat_track music beats; sigma {protocol.beat_sigma:g} frame)")
    print(f"done in {time.perf_counter() - started:.0f} s")
    return 0
