"""The Python API: load a model, generate dances as numpy arrays, save them, score them.

    import rd_jax
    model = rd_jax.load_model("bundled")               # or a training workdir
    dances = rd_jax.generate(model, ["mBR0.wav", "mPO1.wav"], seconds=22, samples=2)
    dances.frames.shape                                # (4, 440, 219): songs x samples, song-major
    dances.joints.shape                                # (4, 440, 24, 3)
    rd_jax.save(dances, "generated", formats=["npy", "bvh"])
    rd_jax.evaluate(dances, "data/aistpp", protocol="robustdancer", gt_split="protocol")

Every command of the command line is this API plus argument parsing and printing. Bad input
raises rd_jax.errors.UserError (DataError, ExportError and CheckpointError are kinds of it)
with the one-line message the command line prints.
"""
from __future__ import annotations

import dataclasses
import pathlib
import warnings
from typing import Any, NamedTuple

import numpy as np

from rd_jax import motion, workdir as workdir_lib
from rd_jax.bundled import BUNDLED_MODEL
from rd_jax.data import labels, seeds
from rd_jax.data.music import analyze_music, check_beat_source
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import inputs as evaluation_inputs, protocols, scoring
from rd_jax.export import FORMATS, check_output_directory, output_paths, write_outputs
from rd_jax.export.motion_files import check_motion_array, read_motion
from rd_jax.generation import inputs, rollout
from rd_jax.model import ModelConfig, RobustDancer
from rd_jax.progress import progress_bar
from rd_jax.rollout_config import RolloutConfig
from rd_jax.training.config import field_defaults, grouped_dict

SEED_EXTENSIONS = (".npy", ".pkl", ".bvh")


@dataclasses.dataclass(frozen=True)
class Model:
    """A trained model ready to generate (see load_model)."""
    config: ModelConfig
    params: Any                             # the "params" collection
    step: int                               # training step of the checkpoint
    workdir: pathlib.Path                   # the training workdir it was loaded from
    style_seeds: seeds.StyleSeeds | None    # stored seeds per genre (None: no style_seeds.npz)
    run_config: dict                        # the run's training config (TrainConfig.to_dict())

    @property
    def module(self) -> RobustDancer:
        return RobustDancer(self.config)

    @property
    def rollout(self) -> RolloutConfig:
        """How the run says to roll it out by default (RolloutConfig; SPEC §4 for older runs)."""
        return RolloutConfig(**self.run_config.get("rollout", {}))

    @property
    def styles(self) -> list[str]:
        """Genre codes the model has stored seeds of."""
        return [] if self.style_seeds is None else self.style_seeds.genres

    def stored_seeds(self) -> seeds.StyleSeeds:
        """The stored style seeds; UserError when the workdir has none."""
        if self.style_seeds is None:
            raise seeds.missing_seeds_error(self.workdir / seeds.STYLE_SEEDS_FILE)
        return self.style_seeds


def load_model(path="bundled", step="best") -> Model:
    """A training workdir, or "bundled" (the model that ships with rd_jax) -> Model.

    step: "best" (lowest validation loss, else the latest), "latest" or a step number.
    Raises CheckpointError when the workdir holds no usable checkpoint, UserError for a
    malformed style_seeds.npz.
    """
    workdir = BUNDLED_MODEL if str(path) == "bundled" else pathlib.Path(path)
    loaded = workdir_lib.load_checkpoint_for_inference(workdir, str(step), config_defaults=field_defaults(),
                                                       normalize=grouped_dict)
    seeds_path = workdir / seeds.STYLE_SEEDS_FILE
    stored = seeds.load_style_seeds(seeds_path) if seeds_path.is_file() else None
    return Model(loaded.model_config, loaded.params, loaded.step, workdir, stored, loaded.config)


class Music(NamedTuple):
    """A song's conditioning at 20 fps, as music_features returns it."""
    features: np.ndarray      # (T, 32) float32: 20 MFCC and 12 chroma (CENS) per frame
    onset_frames: np.ndarray  # (K,) int64 onsets: the paper's beat events
    beat_frames: np.ndarray   # (M,) int64 librosa beat_track beats
    duration_s: float
    name: str                 # names the dances made to it ("mBR0" for mBR0.wav)
    path: pathlib.Path | None  # the audio, muxed into saved mp4s (None: silent mp4)


def music_features(path) -> Music:
    """An audio file (wav, flac, ogg, mp3; any rate) -> its Music (SPEC §1.4).

    Raises DataError naming the file when it is missing, undecodable, silent or under 2 s.
    """
    path = pathlib.Path(path)
    analysis = analyze_music(path)
    return Music(analysis.features, analysis.onset_frames, analysis.beat_frames, analysis.duration_s,
                 path.stem, path)


@dataclasses.dataclass(frozen=True)
class Dances:
    """Generated dances at 20 fps. N = songs x samples, song-major: dance i is sample
    i % samples of song i // samples. T = lengths.max(); rows are zero past their length."""
    frames: np.ndarray    # (N, T, 219) float32 frame vectors (SPEC §1.2), the seed first
    contacts: np.ndarray  # (N, T, 2) float32 predicted foot contacts (rd_jax.export.foot_lock)
    joints: np.ndarray    # (N, T, 24, 3) float32 FK joints, metres, y up
    lengths: np.ndarray   # (N,) int64 frames of each dance
    names: tuple          # (N,) output names: the song's, + "_sample<i>" with several samples
    songs: tuple          # (N,) name of each dance's song
    styles: tuple         # (N,) genre danced in; None when a seed clip is its own exemplar
    music: tuple          # (N,) audio path of each dance's song, or None
    fps: int = motion.FPS


def load_seed_motion(seed_motion, contact_threshold_m_s: float = labels.CONTACT_THRESHOLD_M_S,
                     min_frames: int = motion.WINDOW) -> np.ndarray:
    """A seed motion file (.npy 20 fps frame vectors, AIST++ .pkl or SMPL-skeleton .bvh) or a
    (T, 219|221) array at 20 fps -> (T20, 221) float32 frames at 20 fps, T20 >= min_frames.

    Raises UserError naming the file: unsupported type, unreadable, wrong shape, NaN/inf,
    blocks that are not rotations, or fewer than `min_frames` frames at 20 fps.
    """
    if isinstance(seed_motion, (str, pathlib.Path)):
        source = read_motion(seed_motion, allow_joints=False, extensions=SEED_EXTENSIONS, what="seed motion file")
        pose, fps, name = source.pose, source.fps, source.path
    else:
        array = check_motion_array(seed_motion, "seed_motion", allow_joints=False)
        pose, fps, name = array[:, :motion.POSE_DIM].astype(np.float64), motion.FPS, "seed_motion"
    return inputs.seed_clip(pose, fps, name, contact_threshold_m_s, min_frames)


class _Song(NamedTuple):
    music: Music
    style: str | None
    num_frames: int                       # T: seed included
    conditioning: inputs.SongConditioning
    seed_frames: np.ndarray               # (samples, W, 221)
    motion_exemplars: np.ndarray          # (samples, W, 221)


def choose_style(model: Model, song, style=None, song_style: str | None = None) -> seeds.StyleChoice:
    """The style `song` (an audio path or a Music) dances in from stored seeds: `style` (a genre
    code or name), else its own (`song_style`, or the genre of the AIST++ music id it is named
    after) when the model has seeds of it, else the model's first style with a note saying so
    (rd_jax.data.seeds.choose_style, the rule of `generate` and `demo`). UserError when the
    model has no stored seeds of the style chosen.
    """
    if isinstance(song, Music):
        song = song.path if song.path is not None else song.name
    stored = model.stored_seeds()
    choice = seeds.choose_style(style, song, stored.genres, song_style)
    stored.for_genre(choice.style)  # UserError when there is no seed of that style
    return choice


def _song_styles(model: Model, songs: list, style, seeded: bool) -> list:
    """One genre code (or None: a seed clip that is its own exemplar) per song, as `generate`
    documents; a note on a style that is not the song's own is a warning."""
    if style is None or isinstance(style, str):
        styles = [style] * len(songs)
    else:
        styles = list(style)
        if len(styles) != len(songs):
            raise UserError(f"style: {plural(len(styles), 'style')} for {plural(len(songs), 'song')}")
    choices = [None if requested is None and seeded else choose_style(model, song, requested)
               for requested, song in zip(styles, songs)]
    for choice in choices:
        if choice is not None and choice.note:
            warnings.warn(choice.note, stacklevel=3)
    return [None if choice is None else choice.style for choice in choices]


def _song_name(song) -> str:
    return song.name if isinstance(song, Music) else pathlib.Path(song).stem


def generate(model: Model, music, *, seconds: float | None = None, style=None, seed_motion=None,
             samples: int = 1, beats: str | None = None, rollout_config: RolloutConfig | None = None,
             key=None, per_song_batches: bool = False,
             progress: bool = True) -> Dances:
    """Dances for songs (SPEC §4), all of them from one jitted batched rollout.

    Args:
      model: a Model (load_model).
      music: a song or a list of songs, each an audio path or a Music (music_features).
      seconds: length of every dance including the seed; None: each song's own length. A
        dance longer than its song loops the music (features and beat events).
      style: a genre code or name for every song, or a list with one per song. None: the genre
        of a song named after an AIST++ music id (mBR0.wav -> Break) when the model has
        stored seeds of it, else the model's first style, with a warning that says so
        (choose_style); with `seed_motion` and no style the seed clip is its own motion exemplar
        (the rollout config's motion_exemplar says which clip is the exemplar otherwise).
      seed_motion: None (stored seeds of the style), a motion file (.npy 20 fps frame vectors,
        AIST++ .pkl, SMPL-skeleton .bvh) or a (T, 219|221) array at 20 fps.
      samples: dances per song. The model runs without dropout, so samples differ by seed and
        motion exemplar: sample i takes stored seed i (mod K) of the style and its exemplar,
        or with `seed_motion` the i-th of `samples` evenly spaced windows of the clip.
      beats: the music events behind the beat context, "onset" (the paper) or "beat_track";
        None: the rollout config's.
      rollout_config: beat source, physical constraints and dropout sampling (RolloutConfig);
        None: the model's own (Model.rollout: SPEC §4 unless its preset says otherwise).
      key: a jax PRNG key for dropout sampling; None: key 0 when the rollout config samples,
        else no sampling.
      per_song_batches: one rollout per song (batch = samples) instead of one for all: what
        the `generate` command does, so that its files repeat earlier runs bit for bit (XLA's
        float rounding depends on the batch size and on the longest song in it; the dances
        agree to that rounding, which a long rollout amplifies).
      progress: show progress bars (on a terminal).
    Returns:
      Dances; the first W (= model.config.window) frames of each are its seed.
    Every input is checked before anything is generated.
    """
    songs = [music] if isinstance(music, (str, pathlib.Path, Music)) else list(music)
    if not songs:
        raise UserError("music: no song given")
    if samples < 1:
        raise UserError(f"--samples must be at least 1, got {samples}")
    if seconds is not None and not seconds > 0:
        raise UserError(f"--seconds must be positive, got {seconds}")
    settings = model.rollout if rollout_config is None else rollout_config
    if beats is not None:
        settings = dataclasses.replace(settings, beat_source=beats)
    beats = settings.beat_source
    check_beat_source(beats)
    config, window = model.config, model.config.window
    styles = _song_styles(model, songs, style, seeded=seed_motion is not None)
    stored = model.style_seeds
    seed_clip = None
    if seed_motion is not None:
        threshold = stored.contact_threshold_m_s if stored is not None else labels.CONTACT_THRESHOLD_M_S
        seed_clip = load_seed_motion(seed_motion, threshold, window)
    named = {}
    for song in songs:
        name = _song_name(song)
        if name in named:
            raise UserError(f"{song} and {named[name]} would write the same output files")
        named[name] = song

    planned = []
    for song, song_style in progress_bar(list(zip(songs, styles)), enabled=progress and len(songs) > 1,
                                         desc="analyse music", unit="song"):
        song = song if isinstance(song, Music) else music_features(song)
        where = song.path if song.path is not None else song.name
        num_frames = len(song.features) if seconds is None else int(round(seconds * motion.FPS))
        if num_frames <= window:
            cause = "the song's length" if seconds is None else f"--seconds {seconds:g}"
            raise UserError(f"{where}: the dance would have {plural(num_frames, 'frame')} ({cause}); it must be "
                            f"longer than its {window}-frame seed")
        conditioning = inputs.loop_music(song, num_frames, beats, config.beat_cap)
        seed_frames, exemplars = inputs.seeds_and_exemplars(song_style, samples, seed_clip, stored, window,
                                                            settings.motion_exemplar)
        planned.append(_Song(song, song_style, num_frames, conditioning, seed_frames, exemplars))
    first = planned[0]
    distinct = len({(s.tobytes(), e.tobytes()) for s, e in zip(first.seed_frames, first.motion_exemplars)})
    if distinct < samples:
        warnings.warn(f"only {plural(distinct, 'distinct seed')} for the {samples} samples per song: the model "
                      "is deterministic, so some dances repeat (use a longer --seed-motion)")

    lengths = np.repeat([song.num_frames for song in planned], samples)
    batches = [[song] for song in planned] if per_song_batches else [planned]
    generated = np.zeros((len(lengths), lengths.max(), config.frame_dim), np.float32)
    first_row = 0
    for batch in batches:
        dances = _roll_out(model, batch, samples, key, settings, progress)
        generated[first_row:first_row + len(dances), :dances.shape[1]] = dances
        first_row += len(dances)
    joints = np.zeros(generated.shape[:2] + (24, 3), np.float32)
    for index, length in enumerate(lengths):  # as rd_jax.export.write_outputs computes them
        pose = motion.rigid_frames(generated[index, :length].astype(np.float64))[:, :motion.POSE_DIM]
        joints[index, :length] = motion.frames_to_joints(pose)
    names = [song.music.name if samples == 1 else f"{song.music.name}_sample{i}"
             for song in planned for i in range(samples)]
    per_dance = lambda value: tuple(value(song) for song in planned for _ in range(samples))
    return Dances(generated[..., :motion.POSE_DIM], generated[..., motion.POSE_DIM:], joints, lengths,
                  tuple(names), per_dance(lambda song: song.music.name), per_dance(lambda song: song.style),
                  per_dance(lambda song: song.music.path))


def _roll_out(model: Model, songs: list[_Song], samples: int, key, settings: RolloutConfig,
              progress: bool) -> np.ndarray:
    """The dances of `songs` (song-major) from one rollout -> (N, max frames, 221), zero-padded."""
    lengths = np.repeat([song.num_frames for song in songs], samples)
    features = np.zeros((len(lengths), lengths.max(), model.config.music_dim), np.float32)
    frames_to_next_beat = np.full((len(lengths), lengths.max()), model.config.beat_cap, np.int32)
    for index, song in enumerate(songs):
        rows = slice(index * samples, (index + 1) * samples)
        features[rows, :song.num_frames] = song.conditioning.features
        frames_to_next_beat[rows, :song.num_frames] = song.conditioning.frames_to_next_beat
    return rollout.rollout(model.module, {"params": model.params}, np.concatenate([song.seed_frames for song in songs]),
                           features, frames_to_next_beat, np.concatenate([song.motion_exemplars for song in songs]),
                           lengths, rng=key, settings=settings, progress=progress)


def check_save(out_dir, formats=FORMATS):
    """UserError when `save` could not write `formats` into `out_dir` (nothing is created)."""
    output_paths("dance", formats)  # ExportError for unknown names
    check_output_directory(out_dir)


def save(dances: Dances, out_dir, formats=FORMATS, *, lock_feet: bool = False,
         progress: bool = True) -> list[dict[str, pathlib.Path]]:
    """Write every dance as `<out_dir>/<name>.<ext>` (rd_jax.export.write_outputs: pkl, npy,
    joints, bvh, mp4 with its song muxed in) -> per dance, format -> path written."""
    formats, out_dir = tuple(formats), pathlib.Path(out_dir)
    check_save(out_dir, formats)
    written = []
    for index, name in enumerate(dances.names):
        length = dances.lengths[index]
        frames = np.concatenate([dances.frames[index, :length], dances.contacts[index, :length]], axis=-1)
        title = f"{dances.songs[index]} ({dances.styles[index] or 'seed style'})"
        written.append(write_outputs(frames, out_dir / name, formats, fps=dances.fps, music_path=dances.music[index],
                                     title=title, lock_feet=lock_feet, progress=progress))
    return written


def evaluate(pred, gt, protocol="robustdancer", *, gt_split=None, music_dir=None, style=False,
             style_model=None, gt_beat_align=False, joints_fps=None, cache=True, cache_dir=None,
             progress: bool = True) -> dict:
    """FID_k, FID_g, Dist_k, Dist_g (+ BeatAlign with music_dir, Acc_S with style) of generated
    dances against ground truth, under a named protocol (SPEC §5).

    Args:
      pred: a folder of generated motion files (.npy joints or frame vectors, AIST++ .pkl) or
        Dances; each is matched to its music and genre by the AIST++ music id in its name. A
        folder counts each dance once: of the files `save` writes for one dance (NAME.npy,
        NAME.pkl, NAME_joints.npy) the first of that order is scored, and they must hold the
        same motion (else UserError naming both files).
      gt: a folder of ground-truth motion files (one per dance, as pred), or the AIST++ root
        with gt_split ("protocol": the protocol's GT set, or "train", "val", "test", "all";
        minus the ignore list).
      protocol: "robustdancer", "fact", "bailando", or a rd_jax.evaluation.protocols.Protocol
        (e.g. one `with_crop` another crop).
      music_dir: music per music id (`<id>.npy` beat one-hots or audio) for BeatAlign.
      style: also Acc_S from a linear SVC on the GT's genres (loaded from / saved to style_model).
      gt_beat_align: also the GT's BeatAlign. joints_fps: rate of (T, 24, 3) joint files.
      cache, cache_dir: GT features are cached by file content (default ~/.cache/rd_jax).
    Returns:
      the result dict (what `evaluate --json` writes): the protocol's description, counts,
      "inputs" (per side: the source, e.g. which GT split of which folder, the number of
      dances, the files not scored; the generated dances shorter than the protocol's crop)
      and every metric. Dances shorter than the crop also give a warning.
    """
    protocol = protocols.get_protocol(protocol) if isinstance(protocol, str) else protocol
    if isinstance(pred, Dances):
        pred = [evaluation_inputs.GeneratedMotion(name, pred.joints[i, :pred.lengths[i]], pred.fps)
                for i, name in enumerate(pred.names)]
    cache_dir = (cache_dir or evaluation_inputs.default_cache_dir()) if cache else None
    return scoring.evaluate(pred, gt, protocol, gt_split=gt_split, music_dir=music_dir,
                            style=style, style_model=style_model, gt_beat_align=gt_beat_align,
                            joints_fps=joints_fps, cache_dir=cache_dir, progress=progress)

