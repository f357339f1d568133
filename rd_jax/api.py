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
with the one-line message the command line prints; every function checks its arguments first
(ArgumentError, a UserError, naming the argument, what it got and what it takes).
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import pathlib
import warnings
from typing import Any

import numpy as np

from rd_jax import motion, workdir as workdir_lib
from rd_jax.bundled import BUNDLED_MODEL
from rd_jax.data import labels, seeds
from rd_jax.errors import ArgumentError, UserError
from rd_jax.evaluation import inputs as evaluation_inputs, protocols, scoring
from rd_jax.export import FORMATS, check_output_directory, output_paths, video, write_outputs
from rd_jax.export.motion_files import check_motion_array, read_motion
from rd_jax.generation import inputs, planning, rollout
from rd_jax.generation.planning import Music
from rd_jax.model import ModelConfig, RobustDancer
from rd_jax.rollout_config import BEAT_SOURCES, RolloutConfig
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
    Raises CheckpointError when the workdir holds no usable checkpoint (a damaged file
    included), UserError for a malformed style_seeds.npz.
    """
    workdir = BUNDLED_MODEL if str(path) == "bundled" else planning.check_path(path, "path", "a training workdir")
    _check_step(step)
    loaded = load_checkpoint(workdir, str(step))
    seeds_path = workdir / seeds.STYLE_SEEDS_FILE
    stored = seeds.load_style_seeds(seeds_path) if seeds_path.is_file() else None
    return Model(loaded.model_config, loaded.params, loaded.step, workdir, stored, loaded.config)


def _check_step(step):
    text = str(step)
    if isinstance(step, bool) or not (isinstance(step, (str, int)) and (text in ("best", "latest") or text.isdigit())):
        raise ArgumentError(f'step must be "best", "latest" or a step number, got {step!r}')


def load_checkpoint(workdir, step: str = "best") -> workdir_lib.InferenceCheckpoint:
    """workdir.load_checkpoint_for_inference with this package's config defaults and layout (a
    damaged checkpoint file is one CheckpointError naming it: workdir.damaged_checkpoint_error)."""
    return workdir_lib.load_checkpoint_for_inference(workdir, step, config_defaults=field_defaults(),
                                                    normalize=grouped_dict)


def music_features(path, seconds: float | None = None) -> Music:
    """An audio file (wav, flac, ogg, mp3; any rate) -> its Music (SPEC §1.4); with `seconds`
    only what a dance of that length needs (rd_jax.data.music.analyze_music).

    Raises DataError naming the file when it is missing, undecodable, silent or under 2 s.
    """
    planning.check_request(seconds=seconds)
    return planning.music_features(path, seconds)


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


def choose_style(model: Model, song, style=None, song_style: str | None = None) -> seeds.StyleChoice:
    """The style `song` (an audio path or a Music) dances in from stored seeds: `style` (a genre
    code or name), else its own (`song_style`, or the genre of the AIST++ music id it is named
    after) when the model has seeds of it, else the model's first style with a note saying so
    (rd_jax.data.seeds.choose_style, the rule of `generate` and `demo`). UserError when the
    model has no stored seeds of the style chosen.
    """
    return planning.choose_style(model.style_seeds, model.workdir / seeds.STYLE_SEEDS_FILE, song, style, song_style)


def generate(model: Model, music, *, seconds: float | None = None, style=None, seed_motion=None,
             samples: int = 1, beats: str | None = None, rollout_config: RolloutConfig | None = None,
             key=None, per_song_batches: bool = False, progress: bool = True) -> Dances:
    """Dances for songs (SPEC §4) from one jitted batched rollout (rd_jax.generation.planning).

    Args:
      model: a Model (load_model). music: a song or a list of songs, each an audio path or a Music.
      seconds: length of every dance including the seed; None: each song's own length. A
        dance longer than its song loops the music (features and beat events).
      style: a genre code or name for every song, or a list with one per song. None: the genre
        of a song named after an AIST++ music id (mBR0.wav -> Break) when the model has
        stored seeds of it, else the model's first style, with a Note warning that says so
        (choose_style); with `seed_motion` and no style the seed clip is its own motion exemplar
        (the rollout config's motion_exemplar says which clip is the exemplar otherwise).
      seed_motion: None (stored seeds of the style), a motion file (.npy 20 fps frame vectors,
        AIST++ .pkl, SMPL-skeleton .bvh) or a (T, 219|221) array at 20 fps.
      samples: dances per song, differing by seed and motion exemplar (no dropout): sample i
        takes stored seed i (mod K) of the style and its exemplar, or with `seed_motion` the
        i-th of `samples` evenly spaced windows of the clip.
      beats: the music events of the beat context, "onset" (the paper) or "beat_track"; None:
        the rollout config's. rollout_config: a RolloutConfig; None: Model.rollout.
      key: a jax PRNG key for dropout sampling; None: key 0 when the rollout config samples.
      per_song_batches: one rollout per song (batch = samples), as the `generate` command does so
        its files repeat earlier runs bit for bit (XLA's rounding depends on the batch and its
        longest song). A request too large for memory in one batch is rolled out in several.
      progress: show progress bars (on a terminal).
    Returns Dances; the first W (= model.config.window) frames of each are its seed. Every
    input is checked (ArgumentError, a UserError, naming it) before anything is generated.
    """
    plan, settings = _plan(model, music, seconds, style, seed_motion, samples, beats, rollout_config, key,
                           per_song_batches, progress)
    return _dances(plan, _roll_out(model, plan, settings, key, progress))


def _plan(model, music, seconds, style, seed_motion, samples, beats, rollout_config, key, per_song_batches,
          progress) -> tuple[planning.Plan, RolloutConfig]:
    """generate's arguments checked, its songs analysed and batched -> (plan, rollout settings)."""
    _expect(model, Model, "model", "a Model (rd_jax.load_model)")
    songs = planning.song_list(music)
    planning.check_request(samples=samples, seconds=seconds, key=key)
    settings = _rollout_settings(model, rollout_config, beats)
    config, stored = model.config, model.style_seeds
    styles = planning.song_styles(stored, model.workdir / seeds.STYLE_SEEDS_FILE, songs, style,
                                  seeded=seed_motion is not None)
    seed_clip = None if seed_motion is None else load_seed_motion(seed_motion, planning.contact_threshold(stored),
                                                                  config.window)
    plan = planning.plan_songs(config, stored, songs, styles, seed_clip, samples=samples, seconds=seconds,
                               beats=settings.beat_source, per_song_batches=per_song_batches, progress=progress,
                               latent_candidates=settings.latent_candidates, motion_exemplar=settings.motion_exemplar)
    return plan, settings


def _roll_out(model: Model, plan: planning.Plan, settings: RolloutConfig, key, progress: bool,
              on_frames=None) -> np.ndarray:
    """The plan's batches rolled out -> (N, T, 221) frames of its dances (song-major), zeros
    past each dance's length. on_frames(rows, first, frames): called with each chunk's (rows,
    F, 221) frames [first, first + F) of the dances `rows` while the next chunk runs."""
    config = model.config
    generated = np.zeros((len(plan.lengths), plan.lengths.max(), config.frame_dim), np.float32)
    for batch in plan.batches:
        rows = plan.batch_rows(batch)
        run = rollout.prepare_rollout(model.module, {"params": model.params}, **plan.batch_inputs(batch, config),
                                      rng=key, settings=settings)
        for first, frames in run.frames({"params": model.params}, progress):
            generated[rows, first:first + frames.shape[1]] = frames
            if on_frames is not None:
                on_frames(rows, first, frames)
    return generated


def generate_and_save(model: Model, music, out_dir, formats=FORMATS, *, seconds: float | None = None, style=None,
                      seed_motion=None, samples: int = 1, beats: str | None = None,
                      rollout_config: RolloutConfig | None = None, key=None, per_song_batches: bool = False,
                      progress: bool = True) -> tuple[Dances, list[dict[str, pathlib.Path]]]:
    """`generate(model, music, ...)` then `save(dances, out_dir, formats)`, with each dance's mp4
    drawn and encoded while the rollout makes its frames (rd_jax.export.video.VideoStream, its
    music encoded beside it), sharing the CPU with it (on 2 cores drawing, H.264 and AAC take about
    twice the rollout's own time: a 288-s dance's frames in about 5 s alone, 15 s with its mp4).
    The files are those `save` writes; the other formats are written after the rollout, while
    the last videos finish. Arguments as for `generate` and `save` -> (Dances, per dance:
    format -> path written). Nothing is written before every argument is checked; an error or
    an interruption leaves no partial file.
    """
    out_dir, formats = check_save(out_dir, formats)
    plan, settings = _plan(model, music, seconds, style, seed_motion, samples, beats, rollout_config, key,
                           per_song_batches, progress)
    names, titles, music_paths = _names(plan), _titles(plan), plan.per_dance(lambda song: song.music.path)
    streams: dict[int, video.VideoStream] = {}
    mp4 = "mp4" in formats
    # the joints each mp4 is drawn from, kept for the Dances (as _dances would compute them)
    joints = np.zeros((len(plan.lengths), plan.lengths.max(), 24, 3), np.float32) if mp4 else None
    with contextlib.ExitStack() as open_streams:

        def on_frames(rows, first, frames):
            for row, dance in zip(rows.tolist(), frames):
                length = int(plan.lengths[row])
                if first == 0:  # the seed: the dance's mp4 starts
                    streams[row] = open_streams.enter_context(video.VideoStream(
                        output_paths(out_dir / names[row], ("mp4",))["mp4"], length, motion.FPS,
                        music_path=music_paths[row], title=titles[row], progress=False))
                chunk = _joints(dance[:max(0, length - first)])  # FK is per frame: as of the whole dance
                joints[row, first:first + len(chunk)] = chunk
                streams[row].add(chunk)

        dances = _dances(plan, _roll_out(model, plan, settings, key, progress, on_frames if mp4 else None), joints)
        others = [name for name in formats if name != "mp4"]
        with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="rd_jax_outputs") as pool:
            written = pool.submit(save, dances, out_dir, others, progress=False) if others else None
            for stream in streams.values():  # the encoders finish what is queued meanwhile
                stream.close()
            paths = written.result() if written is not None else [{} for _ in names]
    return dances, [{**output_paths(out_dir / name, formats), **dance_paths} for name, dance_paths in zip(names, paths)]


def compile_generate(model: Model, seconds: float, *, samples: int = 1, beats: str | None = None,
                     rollout_config: RolloutConfig | None = None, key=None) -> None:
    """Compile what `generate(model, song, seconds=seconds, samples=samples, ...)` runs for one
    song, before any song is chosen or analysed: the call that follows starts at once. The demo
    compiles while its music is analysed on another thread. Other lengths (bucketed by the
    rollout's chunks), settings or batches compile again when generated. Arguments as for
    `generate`; `seconds` is required.
    """
    _expect(model, Model, "model", "a Model (rd_jax.load_model)")
    if seconds is None:
        raise ArgumentError("seconds must be given: the programs depend on the dance's length")
    planning.check_request(samples=samples, seconds=seconds, key=key)
    settings = _rollout_settings(model, rollout_config, beats)
    config = model.config
    frames = int(round(seconds * motion.FPS))
    # Only the shapes matter: a silent song of the dance's length and a still seed clip.
    song = Music(np.zeros((frames, config.music_dim), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64),
                 float(seconds), "compile_generate", None)
    seed_clip = np.zeros((config.window, config.frame_dim), np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the still clip's "only 1 distinct seed" for several samples
        plan = planning.plan_songs(config, model.style_seeds, [song], [None], seed_clip, samples=samples,
                                   seconds=seconds, beats=settings.beat_source, per_song_batches=False,
                                   progress=False, latent_candidates=settings.latent_candidates,
                                   motion_exemplar=settings.motion_exemplar)
    for batch in plan.batches:
        rollout.compile_rollout(model.module, {"params": model.params}, **plan.batch_inputs(batch, config), rng=key,
                                settings=settings)


def _expect(value, kind, name: str, takes: str):
    if not isinstance(value, kind):
        raise ArgumentError(f"{name} must be {takes}, got {planning.shown(value)}")


def _rollout_settings(model: Model, rollout_config, beats) -> RolloutConfig:
    """The rollout config `generate` runs, its `beats` applied (the rollout itself samples with
    key 0 when its config samples and no key is given)."""
    if rollout_config is not None:
        _expect(rollout_config, RolloutConfig, "rollout_config", "a RolloutConfig or None")
    settings = model.rollout if rollout_config is None else rollout_config
    if beats is not None:
        if beats not in BEAT_SOURCES:
            raise ArgumentError(f"beats must be one of {', '.join(map(repr, BEAT_SOURCES))} or None, got {beats!r}")
        settings = dataclasses.replace(settings, beat_source=beats)
    return settings  # a RolloutConfig checks its own beat source


def _joints(frames: np.ndarray) -> np.ndarray:
    """(T, 221) rolled-out frames -> (T, 24, 3) float64 FK joints, as write_outputs computes them
    (and draws the mp4 from: Dances keep them as float32)."""
    pose = motion.rigid_frames(frames.astype(np.float64))[:, :motion.POSE_DIM]
    return motion.frames_to_joints(pose)


def _names(plan: planning.Plan) -> list[str]:
    """Output name of each dance: its song's, + "_sample<i>" with several samples."""
    return [song.music.name if plan.samples == 1 else f"{song.music.name}_sample{i}"
            for song in plan.songs for i in range(plan.samples)]


def _titles(plan: planning.Plan) -> tuple:
    """The mp4's caption of each dance: its song and the style it dances."""
    return plan.per_dance(lambda song: _title(song.music.name, song.style))


def _title(song: str, style) -> str:
    return f"{song} ({style or 'seed style'})"


def _dances(plan: planning.Plan, generated: np.ndarray, joints: np.ndarray | None = None) -> Dances:
    """Rolled-out frames (N, T, 221) of a plan -> Dances, with the joints write_outputs computes
    (`joints`: those (N, T, 24, 3) already computed from the frames, as generate_and_save has)."""
    lengths = plan.lengths
    if joints is None:
        joints = np.zeros(generated.shape[:2] + (24, 3), np.float32)
        for index, length in enumerate(lengths):
            joints[index, :length] = _joints(generated[index, :length])
    return Dances(generated[..., :motion.POSE_DIM], generated[..., motion.POSE_DIM:], joints, lengths,
                  tuple(_names(plan)), plan.per_dance(lambda song: song.music.name),
                  plan.per_dance(lambda song: song.style), plan.per_dance(lambda song: song.music.path))


def check_save(out_dir, formats=FORMATS) -> tuple[pathlib.Path, tuple[str, ...]]:
    """UserError when `save` could not write `formats` into `out_dir` (nothing is created);
    -> (out_dir, formats) as save takes them."""
    out_dir = planning.check_path(out_dir, "out_dir", "a folder to write into")
    names = ", ".join(FORMATS)
    if isinstance(formats, str) or not isinstance(formats, (list, tuple, set, frozenset)) or \
            not all(isinstance(name, str) for name in formats):
        raise ArgumentError(f"formats must be a list of output format names ({names}), got {planning.shown(formats)}")
    if not formats:
        raise ArgumentError(f"formats is empty: give at least one of {names}")
    formats = tuple(formats)
    output_paths("dance", formats)  # ExportError for unknown names
    check_output_directory(out_dir)
    return out_dir, formats


def save(dances: Dances, out_dir, formats=FORMATS, *, lock_feet: bool = False,
         progress: bool = True) -> list[dict[str, pathlib.Path]]:
    """Write every dance as `<out_dir>/<name>.<ext>` (rd_jax.export.write_outputs: pkl, npy,
    joints, bvh, mp4 with its song muxed in) -> per dance, format -> path written."""
    _expect(dances, Dances, "dances", "Dances (rd_jax.generate)")
    out_dir, formats = check_save(out_dir, formats)
    written = []
    for index, name in enumerate(dances.names):
        length = dances.lengths[index]
        frames = np.concatenate([dances.frames[index, :length], dances.contacts[index, :length]], axis=-1)
        title = _title(dances.songs[index], dances.styles[index])
        written.append(write_outputs(frames, out_dir / name, formats, fps=dances.fps, music_path=dances.music[index],
                                     title=title, lock_feet=lock_feet, progress=progress))
    return written


def evaluate(pred, gt, protocol="robustdancer", *, gt_split=None, music_dir=None, style=False,
             style_model=None, gt_beat_align=False, joints_fps=None, cache=True, cache_dir=None,
             progress: bool = True, gt_joints_fps=None) -> dict:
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
      gt_beat_align: also the GT's BeatAlign. joints_fps, gt_joints_fps: rate of generated / GT
        (T, 24, 3) joint files that store none (no sidecar; default the protocol's, with a warning).
      cache, cache_dir: GT features are cached by file content (default ~/.cache/rd_jax).
    Returns:
      the result dict (what `evaluate --json` writes): the protocol's description, counts,
      "inputs" (per side: the source, e.g. which GT split of which folder, the number of
      dances, the files not scored; the generated dances shorter than the protocol's crop)
      and every metric. Dances shorter than the crop also give a warning.
    """
    if not isinstance(pred, Dances):
        planning.check_path(pred, "pred", "Dances (rd_jax.generate) or a folder of generated motion files")
    planning.check_path(gt, "gt", "a folder of ground-truth motion files or the AIST++ root")
    _expect(protocol, (str, protocols.Protocol), "protocol", f"a protocol name ({', '.join(protocols.PROTOCOLS)}) "
            "or a rd_jax.evaluation.protocols.Protocol")
    protocol = protocols.get_protocol(protocol) if isinstance(protocol, str) else protocol
    if isinstance(pred, Dances):
        pred = [evaluation_inputs.GeneratedMotion(name, pred.joints[i, :pred.lengths[i]], pred.fps)
                for i, name in enumerate(pred.names)]
    cache_dir = (cache_dir or evaluation_inputs.default_cache_dir()) if cache else None
    return scoring.evaluate(pred, gt, protocol, gt_split=gt_split, music_dir=music_dir,
                            style=style, style_model=style_model, gt_beat_align=gt_beat_align,
                            joints_fps=joints_fps, cache_dir=cache_dir, progress=progress,
                            gt_joints_fps=gt_joints_fps)

