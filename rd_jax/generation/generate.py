"""`python -m rd_jax generate`: dances for music files from a trained checkpoint.

Per song: music features and beats over the whole track (onsets by default, SPEC §1.4 / §4),
repeated end to end when `--seconds` asks for more than the song; a 40-frame seed; one
batched rollout for all `--samples`; every requested format via rdjax.export.write_outputs.

Seeds and samples: the model runs without dropout, so samples differ by their seed and
motion style exemplar. Sample i takes
- with `--seed-motion`: the i-th of N evenly spaced 40-frame windows of the clip as its seed,
  and as motion exemplar the stored exemplar i (mod K) of `--style`, or without `--style`
  the seed window itself;
- without: stored seed i (mod K) of the style and its stored exemplar, where the style is
  `--style` or the genre of the song's AIST++ music id (mBR0.wav -> BR).
Output files: `<out>/<song>.<ext>`, or `<out>/<song>_sample<i>.<ext>` for several samples;
frames 0..39 are the seed, frame t is aligned with music time t / 20 s.

Rollout settings (beat source, the physical constraints, dropout sampling) default to the
checkpoint's `rollout` config (RolloutConfig, SPEC §4 unless its preset says otherwise); the
flags override them.

Every input (checkpoint, style, seed, each song) is checked before anything is generated.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import warnings

import jax
import numpy as np
import tqdm

from rd_jax import motion
from rd_jax.cli import UserError
from rd_jax.data import aist, labels, music
from rd_jax.export import FORMATS, output_paths, write_outputs
from rd_jax.generation import inputs, rollout, seeds
from rd_jax.model import RobustDancer
from rd_jax.model.config import RolloutConfig
from rd_jax.training import checkpoint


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
                             "each song's AIST++ music id")
    parser.add_argument("--seconds", type=float,
                        help="length of each dance including the 2 s seed (default: the song's "
                             "length; a longer dance loops the music)")
    parser.add_argument("--samples", type=int, default=1, help="dances per song, generated in one batch")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("generated"), help="output directory")
    parser.add_argument("--formats", default=",".join(FORMATS),
                        help=f"comma-separated subset of {','.join(FORMATS)} (default: all)")
    parser.add_argument("--beats", choices=music.BEAT_SOURCES,
                        help="music events driving the beat context (default: the checkpoint's rollout "
                             "config; onset, as the paper, unless its preset says otherwise)")
    add_rollout_arguments(parser)


def add_rollout_arguments(parser):
    """--ground / --plant-feet / --dropout-sampling (each with a --no- form), --sampling-dropout
    RATE, --upright DEG and --joint-limits SIGMAS:
    RolloutConfig fields, default the checkpoint's."""
    for name, text in (("ground", "keep the lowest joint on the seed's floor at every step"),
                       ("plant-feet", "stop a foot with predicted contact from sliding at every step"),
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


def rollout_settings(args, saved_config: dict) -> RolloutConfig:
    """The checkpoint's RolloutConfig with the flags that were given applied."""
    settings = RolloutConfig(**saved_config.get("rollout", {}))
    given = {"beat_source": args.beats, "ground": args.ground, "plant_feet": args.plant_feet,
             "dropout_sampling": args.dropout_sampling, "upright_deg": args.upright,
             "joint_limit_sigmas": args.joint_limits, "sampling_dropout": args.sampling_dropout}
    return dataclasses.replace(settings, **{k: v for k, v in given.items() if v is not None})


def parse_style(text: str) -> str:
    """A genre code or name (case-insensitive) -> the code; UserError for anything else."""
    wanted = text.strip().lower()
    for code, name in zip(aist.GENRES, aist.GENRE_NAMES):
        if wanted in (code.lower(), name.lower()):
            return code
    raise UserError(f"unknown style {text!r}; known: "
                    + ", ".join(f"{code} ({name})" for code, name in zip(aist.GENRES, aist.GENRE_NAMES)))


def parse_formats(text: str) -> tuple[str, ...]:
    formats = tuple(part.strip() for part in text.split(",") if part.strip())
    if not formats:
        raise UserError("--formats is empty")
    output_paths("dance", formats)  # ExportError (a UserError) for unknown names
    return formats


def check_output_directory(out: pathlib.Path):
    """UserError when `out` cannot become a directory of new files (checked, not created, here)."""
    existing = next(parent for parent in (out, *out.parents) if parent.exists())
    if not existing.is_dir():
        raise UserError(f"--out {out}: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UserError(f"--out {out}: {existing} is not writable")


def song_style(path: pathlib.Path, style: str | None) -> str | None:
    """--style, else the genre of an AIST++ music id file name, else None."""
    if style is not None:
        return style
    try:
        return aist.music_genre(path.stem)
    except aist.DataError:
        return None


@dataclasses.dataclass(frozen=True)
class SongJob:
    music_path: pathlib.Path
    style: str | None
    num_frames: int                # T: seed included
    conditioning: inputs.SongConditioning
    seed_frames: np.ndarray        # (N, W, 221)
    motion_exemplars: np.ndarray   # (N, W, 221)
    out_stems: tuple               # N output stems


def seeds_and_exemplars(style, samples: int, seed_clip, stored: seeds.StyleSeeds | None, window: int,
                        music_path) -> tuple[np.ndarray, np.ndarray]:
    """(seeds (N, W, 221), motion exemplars (N, W, 221)) for one song, as the module docstring says."""
    if seed_clip is not None:
        seed_frames = inputs.seed_windows(seed_clip, samples, window)
        if style is None:
            return seed_frames, seed_frames
        _, exemplars = stored.for_genre(style)
        return seed_frames, exemplars[np.arange(samples) % len(exemplars)]
    if style is None:
        raise UserError(f"{music_path}: no style to dance in: its name is not an AIST++ music id; "
                        "pass --style or --seed-motion")
    stored_seeds, exemplars = stored.for_genre(style)
    chosen = np.arange(samples) % len(stored_seeds)
    return stored_seeds[chosen], exemplars[chosen]


def prepare_jobs(args, style, model_config, stored, seed_clip) -> list[SongJob]:
    """Analyse every song and fix each dance's inputs and output names; UserError on any problem."""
    window = model_config.window
    stems, jobs = {}, []
    for path in tqdm.tqdm(args.music, desc="analyse music", unit="song", disable=len(args.music) < 2):
        if path.stem in stems:
            raise UserError(f"{path} and {stems[path.stem]} would write the same output files")
        stems[path.stem] = path
        analysis = music.analyze_music(path, beat_source=args.beats, beat_cap=model_config.beat_cap)
        num_frames = len(analysis.features) if args.seconds is None else int(round(args.seconds * motion.FPS))
        if num_frames <= window:
            length = f"its {len(analysis.features)} frames" if args.seconds is None else f"--seconds {args.seconds:g}"
            raise UserError(f"{path}: {length} give a {num_frames}-frame dance; it must be longer than "
                            f"its {window}-frame seed")
        conditioning = inputs.loop_music(analysis, num_frames, args.beats, model_config.beat_cap)
        # a seed file without --style is its own motion exemplar, whatever the song's name says
        this_style = style if seed_clip is not None else song_style(path, style)
        seed_frames, exemplars = seeds_and_exemplars(this_style, args.samples, seed_clip, stored, window, path)
        names = [path.stem] if args.samples == 1 else [f"{path.stem}_sample{i}" for i in range(args.samples)]
        jobs.append(SongJob(path, this_style, num_frames, conditioning, seed_frames, exemplars,
                            tuple(args.out / name for name in names)))
    distinct = len({(s.tobytes(), e.tobytes()) for s, e in zip(jobs[0].seed_frames, jobs[0].motion_exemplars)})
    if distinct < args.samples:
        warnings.warn(f"only {distinct} of the {args.samples} samples per song have distinct seeds; "
                      "the others repeat them (the model is deterministic; use a longer --seed-motion)")
    return jobs


def load_inputs(args, style):
    """(InferenceCheckpoint, stored seeds or None, seed clip (T, 221) or None), all checked."""
    try:
        loaded = checkpoint.load_checkpoint_for_inference(args.checkpoint, args.step)
    except checkpoint.CheckpointError as error:
        raise UserError(str(error)) from None
    seeds_path = args.checkpoint / seeds.STYLE_SEEDS_FILE
    needs_stored = args.seed_motion is None or style is not None
    stored = seeds.load_style_seeds(seeds_path) if needs_stored or seeds_path.is_file() else None
    if style is not None:
        stored.for_genre(style)  # UserError when the checkpoint's data has no seed of that style
    seed_clip = None
    if args.seed_motion is not None:
        threshold = stored.contact_threshold_m_s if stored is not None else labels.CONTACT_THRESHOLD_M_S
        seed_clip = inputs.load_seed_motion(args.seed_motion, threshold, loaded.model_config.window)
    return loaded, stored, seed_clip


def generate_song(model, params, job: SongJob, settings: RolloutConfig = RolloutConfig()) -> np.ndarray:
    """One song's N dances in one batched rollout -> (N, T, 221) float32, seed first."""
    samples = len(job.seed_frames)
    repeat = lambda array: np.broadcast_to(array, (samples,) + array.shape)
    rng = jax.random.key(0) if settings.dropout_sampling else None
    return rollout.rollout(model, {"params": params}, job.seed_frames, repeat(job.conditioning.features),
                           repeat(job.conditioning.frames_to_next_beat), job.motion_exemplars, rng=rng,
                           ground=settings.ground, plant_feet=settings.plant_feet,
                           upright_deg=settings.upright_deg, joint_limit_sigmas=settings.joint_limit_sigmas,
                           sampling_dropout=settings.sampling_dropout or None, progress=True)


def run(args):
    if args.samples < 1:
        raise UserError(f"--samples must be at least 1, got {args.samples}")
    if args.seconds is not None and not args.seconds > 0:
        raise UserError(f"--seconds must be positive, got {args.seconds}")
    style = None if args.style is None else parse_style(args.style)
    formats = parse_formats(args.formats)
    check_output_directory(args.out)
    loaded, stored, seed_clip = load_inputs(args, style)
    settings = rollout_settings(args, loaded.config)
    args.beats = settings.beat_source
    jobs = prepare_jobs(args, style, loaded.model_config, stored, seed_clip)
    model = RobustDancer(loaded.model_config)
    written = 0
    for job in tqdm.tqdm(jobs, desc="songs", unit="song"):
        dances = generate_song(model, loaded.params, job, settings)
        for dance, stem in zip(dances, job.out_stems):
            write_outputs(dance, stem, formats, fps=motion.FPS, music_path=job.music_path,
                          title=f"{job.music_path.stem} ({job.style or 'seed style'})")
            written += 1
    print(f"{written} dance(s) of {len(jobs)} song(s) -> {args.out}")
    return 0
