"""The demo: a dance to a bundled CC0 clip (or any song) with the bundled model, and its BeatAlign.

1. The music (by default the bundled clip `amen`, rd_jax/assets/music/) is checked, then
   looped or cut to `seconds` and written as a WAV in a temporary folder, so the model's
   conditioning, the mp4's soundtrack and the BeatAlign music beats all come from that one
   audio signal.
2. rd_jax.api.generate dances to it with the bundled model (rd_jax/assets/bundled_model/, a
   training workdir; `model` takes any other) from the stored seed of the style, and
   `<out>/<music name>.{pkl,npy,bvh,mp4}` and `<out>/<music name>_joints.npy` are written
   (rd_jax.api.generate_and_save: the mp4 drawn and encoded as the rollout makes its frames).
3. The BeatAlign of the generated frames (all frames after the 2 s seed) is computed from the
   dance's joints with the robustdancer protocol's beat detector (SPEC §5: kinematic beats =
   order-3 minima of the root-relative joint speed, music beats from beat_track, sigma 1 frame).

Nothing is written before the music, the style, the model and the memory the dance needs
have been checked. `python -m rd_jax demo` is this module plus parsing and printing.
"""
from __future__ import annotations

import concurrent.futures
import pathlib
import tempfile
from typing import NamedTuple

import numpy as np

from rd_jax import api, motion
from rd_jax.bundled import BUNDLED_CLIPS, BUNDLED_MODEL, DEFAULT_CLIP, MUSIC_DIR
from rd_jax.data import music as music_lib, seeds
from rd_jax.errors import UserError
from rd_jax.evaluation import inputs as evaluation_inputs, protocols
from rd_jax.evaluation.scoring import BeatAlignReport, beat_align_with_baseline
from rd_jax.export import FORMATS
from rd_jax.generation import options, planning

DEFAULT_SECONDS = 30.0
DEFAULT_OUT = pathlib.Path("demo_output")
BEAT_PROTOCOL = "robustdancer"


def generated_beat_align(joints: np.ndarray, music_beats: np.ndarray, seed_frames: int):
    """BeatAlign of (T, 24, 3) joints at 20 fps against (T,) music beats over frames
    [seed_frames, T), with the robustdancer protocol's detector, beside its shifted-beat chance
    level -> (BeatAlignReport, that protocol)."""
    protocol = protocols.get_protocol(BEAT_PROTOCOL).with_crop(seed_frames, frames=None)
    return beat_align_with_baseline(protocol, joints, music_beats), protocol


def _looped_music(source, seconds: float, folder):
    """`source` looped or cut to `seconds` in `folder` -> (that file, the source's seconds, its
    Music): analysed once, for the conditioning and the BeatAlign beats alike."""
    looped, source_seconds = music_lib.write_looped_audio(source, seconds, folder)
    return looped, source_seconds, api.music_features(looped)


class DemoResult(NamedTuple):
    paths: dict                # format -> written file
    joints: np.ndarray         # (T, 24, 3) FK joints of the dance, seed first
    music_beats: np.ndarray    # (T,) bool beat_track beats of the looped music
    seed_frames: int
    style: str
    source: pathlib.Path
    source_seconds: float
    beat_align: BeatAlignReport  # step 3 of the module docstring, with its chance level
    protocol: protocols.Protocol  # the protocol it was scored with (its score_range, beat order, sigma)


def make_demo(model=BUNDLED_MODEL, *, music=None, clip: str = DEFAULT_CLIP, style=None,
              seconds: float = DEFAULT_SECONDS, out=DEFAULT_OUT, step="best", rollout: dict | None = None,
              formats=FORMATS) -> DemoResult:
    """The three steps of the module docstring, writing `formats` into `out`.

    model: a training workdir; music: a song file (None: the bundled `clip`); style: a genre
    code or name (None: the clip's, else the song's AIST++ music id genre, else the model's
    first, with a Note); rollout: {RolloutConfig field: value} over the model's rollout config.
    """
    model_dir = planning.check_path(model, "model", "a training workdir")
    if not model_dir.is_dir():
        where = "the bundled model is missing" if model_dir == BUNDLED_MODEL else "no such directory"
        raise UserError(f"{model_dir}: {where}; pass --model with a training workdir")
    if clip not in BUNDLED_CLIPS:
        raise UserError(f"clip must be one of {', '.join(sorted(BUNDLED_CLIPS))}, got {clip!r}")
    planning.check_request(seconds=seconds)
    loaded = api.load_model(model_dir, step)
    seed_frames = loaded.config.window
    if round(seconds * motion.FPS) <= seed_frames:
        raise UserError(f"--seconds must be longer than the {seed_frames / motion.FPS:g} s seed, "
                        f"got {seconds:g}")
    source = pathlib.Path(music) if music is not None else MUSIC_DIR / BUNDLED_CLIPS[clip].file
    music_lib.check_audio_path(source)  # at once; the decoding's checks come with the analysis
    clip_style = BUNDLED_CLIPS[clip].style if music is None else None
    (style,) = planning.song_styles(loaded.style_seeds, loaded.workdir / seeds.STYLE_SEEDS_FILE, [source], style,
                                    seeded=False, song_style=clip_style)
    settings = options.apply_rollout_overrides(loaded.rollout, loaded.config, rollout or {})
    api.check_save(out, formats)
    planning.memory_batches(loaded.config, [round(seconds * motion.FPS)], 1, False,  # before the music is looped
                            settings.latent_candidates)

    with tempfile.TemporaryDirectory(prefix="rd_jax_demo_") as folder:
        # The music is looped and analysed on a second thread while this one compiles the
        # rollout. They overlap where the GIL is free: XLA's compiler, the decoding and the
        # spectra (most of a cold run's compile); librosa's import holds it (little when warm).
        with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="rd_jax_music") as pool:
            analysed = pool.submit(_looped_music, source, seconds, folder)
            try:
                api.compile_generate(loaded, seconds, rollout_config=settings)
            finally:
                looped, source_seconds, song = analysed.result()  # the music's error, if any, first
        # the mp4 is drawn and encoded (its music too) while the rollout runs
        dances, (paths,) = api.generate_and_save(loaded, song, out, formats, seconds=seconds, style=style,
                                                 rollout_config=settings)
        joints = dances.joints[0, :dances.lengths[0]]
        # beat_track at the protocols' settings, start_bpm from the source's music id (the looped
        # file keeps its name): what evaluation_inputs.audio_beats would compute again
        music_beats = evaluation_inputs.beat_frames_to_onehot(song.beat_frames, len(joints))
    score, protocol = generated_beat_align(joints, music_beats, seed_frames)
    return DemoResult(paths, joints, music_beats, seed_frames, style, source, source_seconds, score, protocol)
