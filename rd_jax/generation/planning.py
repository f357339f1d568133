"""What a request for dances becomes before anything is generated: checked arguments, each
song's music, style, seeds and length, and the rollout batches that fit in memory.

rd_jax.api.generate is this module plus the rollout. Every check of its arguments is here,
once (the command line calls the same functions before it loads a model), and so is the one
note a song can get (the style it dances in when its own is not available, a Note warning).

Memory: a request is estimated before its music is looped or a program compiled (the dances
it returns, their looped music, and per batch the rollout's buffers and the arrays built
around them, SPEC §4's fixed-capacity history). What cannot fit is refused naming the
estimate and the largest request that fits; what fits only in pieces is rolled out in
batches of dances (each batch with the lengths and inputs it would have had in one batch).
"""
from __future__ import annotations

import math
import numbers
import os
import pathlib
import resource
import warnings
from typing import NamedTuple

import numpy as np

from rd_jax import motion
from rd_jax.data import aist, labels, seeds
from rd_jax.data.music import analyze_music
from rd_jax.errors import ArgumentError, Note, UserError, plural
from rd_jax.generation import inputs, rollout
from rd_jax.progress import progress_bar

# Share of the available memory a request may plan for: the rest is left to the model's
# parameters, XLA's compiled programs and scratch, and whatever else runs beside us.
MEMORY_SHARE = 0.8


class Music(NamedTuple):
    """A song's conditioning at 20 fps, as rd_jax.music_features returns it."""
    features: np.ndarray      # (T, 32) float32: 20 MFCC and 12 chroma (CENS) per frame
    onset_frames: np.ndarray  # (K,) int64 onsets: the paper's beat events
    beat_frames: np.ndarray   # (M,) int64 librosa beat_track beats
    duration_s: float
    name: str                 # names the dances made to it ("mBR0" for mBR0.wav)
    path: pathlib.Path | None  # the audio, muxed into saved mp4s (None: silent mp4)


def shown(value) -> str:
    """A value as an error message quotes it: its repr, cut to 60 characters."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def check_path(value, name: str, what: str) -> pathlib.Path:
    """`value` as a path; ArgumentError unless it is a str or os.PathLike."""
    if not isinstance(value, (str, os.PathLike)) or (isinstance(value, str) and not value):
        raise ArgumentError(f"{name} must be {what} (a str or pathlib.Path), got {shown(value)}")
    return pathlib.Path(value)


def music_features(path, seconds: float | None = None) -> Music:
    """An audio file -> its Music (rd_jax.api.music_features); with `seconds`, of only the part a
    dance of that length needs (rd_jax.data.music.analyze_music)."""
    path = check_path(path, "path", "an audio file")
    analysis = analyze_music(path, seconds=seconds)
    return Music(analysis.features, analysis.onset_frames, analysis.beat_frames, analysis.duration_s,
                 path.stem, path)


def song_list(music) -> list:
    """`generate`'s `music` argument -> its songs (paths or Music); ArgumentError for anything else."""
    single = isinstance(music, (str, os.PathLike, Music))
    songs = [music] if single else list(music) if isinstance(music, (list, tuple)) else None
    takes = "an audio path, a Music (rd_jax.music_features) or a list of them"
    if songs is None:
        raise ArgumentError(f"music must be {takes}, got {shown(music)}")
    if not songs:
        raise UserError("music: no song given")
    for index, song in enumerate(songs):
        if not isinstance(song, Music):
            check_path(song, "music" if single else f"music[{index}]", "an audio path or a Music")
    return songs


def check_music(song: Music, music_dim: int, name: str = "music"):
    """ArgumentError unless a Music has (T, music_dim) finite features and event frames in [0, T)."""
    features = np.asarray(song.features)
    if features.ndim != 2 or features.shape[1] != music_dim or len(features) == 0 or \
            not np.issubdtype(features.dtype, np.number):
        raise ArgumentError(f"{name}: features must be a (frames, {music_dim}) array (rd_jax.music_features), "
                            f"got shape {features.shape}")
    if not np.isfinite(features).all():
        raise ArgumentError(f"{name}: features contain NaN or infinite values")
    for field in ("onset_frames", "beat_frames"):
        frames = np.asarray(getattr(song, field))
        if frames.ndim != 1 or (frames.size and not np.issubdtype(frames.dtype, np.integer)):
            raise ArgumentError(f"{name}: {field} must be a 1-D array of frame numbers, got shape {frames.shape} "
                                f"{frames.dtype}")
        outside = frames[(frames < 0) | (frames >= len(features))]
        if outside.size:
            raise ArgumentError(f"{name}: {field} must be frames in [0, {len(features)}) (its features' length), "
                                f"got {outside[0]}")


def check_request(*, samples=1, seconds=None, key=None):
    """The checks of `generate`'s numbers, shared by the command line (before it loads a model)."""
    if isinstance(samples, bool) or not isinstance(samples, numbers.Integral) or samples < 1:
        raise ArgumentError(f"--samples must be a whole number of at least 1, got {shown(samples)}")
    if seconds is not None:
        if isinstance(seconds, bool) or not isinstance(seconds, numbers.Real):
            raise ArgumentError(f"--seconds must be a number of seconds (or None: each song's length), "
                                f"got {shown(seconds)}")
        if not math.isfinite(seconds * motion.FPS) or not seconds > 0:
            raise ArgumentError(f"--seconds must be positive and finite, got {seconds}")
    if key is not None:
        import jax

        typed = isinstance(key, jax.Array) and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        raw = isinstance(key, (jax.Array, np.ndarray)) and key.shape == (2,) and key.dtype == np.uint32
        if not (typed and key.shape == ()) and not raw:
            raise ArgumentError(f"key must be one jax PRNG key (jax.random.key(0) or jax.random.PRNGKey(0)) "
                                f"or None, got {shown(key)}")


def contact_threshold(stored: seeds.StyleSeeds | None) -> float:
    """The contact threshold a user's seed clip is labelled with: the training cache's."""
    return stored.contact_threshold_m_s if stored is not None else labels.CONTACT_THRESHOLD_M_S


def choose_style(stored: seeds.StyleSeeds | None, seeds_path, song, style=None,
                 song_style: str | None = None) -> seeds.StyleChoice:
    """rd_jax.api.choose_style on a model's stored seeds (None: missing at `seeds_path`)."""
    if isinstance(song, Music):
        song = song.path if song.path is not None else song.name
    if stored is None:
        raise seeds.missing_seeds_error(seeds_path)
    choice = seeds.choose_style(style, song, stored.genres, song_style)
    stored.for_genre(choice.style)  # UserError when there is no seed of that style
    return choice


def song_styles(stored, seeds_path, songs: list, style, seeded: bool, song_style: str | None = None) -> list:
    """One genre code (or None: a seed clip that is its own exemplar) per song, as `generate`
    documents; the note on a style that is not the song's own is a Note warning (the one place
    it is given)."""
    takes = "a genre code or name (" + ", ".join(aist.GENRES) + f"), a list of one per song, or None"
    if style is None or isinstance(style, str):
        styles = [style] * len(songs)
    elif isinstance(style, (list, tuple)) and all(s is None or isinstance(s, str) for s in style):
        styles = list(style)
        if len(styles) != len(songs):
            raise ArgumentError(f"style: {plural(len(styles), 'style')} for {plural(len(songs), 'song')}")
    else:
        raise ArgumentError(f"style must be {takes}, got {shown(style)}")
    choices = [None if requested is None and seeded else choose_style(stored, seeds_path, song, requested, song_style)
               for requested, song in zip(styles, songs)]
    for choice in choices:
        if choice is not None and choice.note:
            warnings.warn(choice.note, Note, stacklevel=3)
    return [None if choice is None else choice.style for choice in choices]


class SongPlan(NamedTuple):
    music: Music
    style: str | None
    num_frames: int                       # T: seed included
    conditioning: inputs.SongConditioning
    seed_frames: np.ndarray               # (samples, W, 221)
    motion_exemplars: np.ndarray          # (samples, W, 221)


class Plan(NamedTuple):
    songs: list[SongPlan]
    samples: int
    batches: list[list[tuple[int, int, int]]]  # per rollout: (song, first sample, end sample) segments

    @property
    def lengths(self) -> np.ndarray:
        return np.repeat([song.num_frames for song in self.songs], self.samples)

    def per_dance(self, value) -> tuple:
        return tuple(value(song) for song in self.songs for _ in range(self.samples))

    def batch_rows(self, batch) -> np.ndarray:
        """Rows of the Dances (song-major) that a batch's dances fill, in its order."""
        return np.concatenate([song * self.samples + np.arange(start, end) for song, start, end in batch])

    def batch_inputs(self, batch, config) -> dict:
        """The rollout's arguments for one batch: seeds, padded music and beats, exemplars, lengths."""
        parts = [(self.songs[song], slice(start, end)) for song, start, end in batch]
        lengths = np.concatenate([np.full(rows.stop - rows.start, song.num_frames) for song, rows in parts])
        features = np.zeros((len(lengths), lengths.max(), config.music_dim), np.float32)
        frames_to_next_beat = np.full((len(lengths), lengths.max()), config.beat_cap, np.int32)
        row = 0
        for song, rows in parts:
            count = rows.stop - rows.start
            features[row:row + count, :song.num_frames] = song.conditioning.features
            frames_to_next_beat[row:row + count, :song.num_frames] = song.conditioning.frames_to_next_beat
            row += count
        return {"seed_frames": np.concatenate([song.seed_frames[rows] for song, rows in parts]),
                "music_features": features, "frames_to_next_beat": frames_to_next_beat,
                "motion_exemplar": np.concatenate([song.motion_exemplars[rows] for song, rows in parts]),
                "num_frames": lengths}


def plan_songs(config, stored, songs: list, styles: list, seed_clip, *, samples: int, seconds, beats: str,
               per_song_batches: bool, progress: bool, latent_candidates: int = 1,
               motion_exemplar: str = "style_dance") -> Plan:
    """Each song's music (analysed when a path), length, looped conditioning, seeds and
    exemplars, and the batches to roll them out in (one, or one per song; smaller where memory
    asks). UserError for a dance no longer than its seed, two songs of one name, a request
    that cannot fit in memory, or a Music whose arrays are malformed."""
    window = config.window
    named = {}
    for song in songs:
        name = song.name if isinstance(song, Music) else pathlib.Path(song).stem
        if name in named:
            raise UserError(f"{song} and {named[name]} would write the same output files")
        named[name] = song
    if seconds is not None:  # refused before any song is read when no length can fit
        memory_batches(config, [_frames(seconds)] * len(songs), samples, per_song_batches, latent_candidates)
    planned, music = [], []
    for index, song in enumerate(progress_bar(songs, enabled=progress and len(songs) > 1, desc="analyse music",
                                              unit="song")):
        if isinstance(song, Music):
            check_music(song, config.music_dim, "music" if len(songs) == 1 else f"music[{index}]")
        else:
            song = music_features(song, seconds)
        music.append(song)
    lengths = [len(song.features) if seconds is None else _frames(seconds) for song in music]
    for song, num_frames in zip(music, lengths):
        if num_frames <= window:
            cause = "the song's length" if seconds is None else f"--seconds {seconds:g}"
            raise UserError(f"{song.path if song.path is not None else song.name}: the dance would have "
                            f"{plural(num_frames, 'frame')} ({cause}); it must be longer than its {window}-frame seed")
    batches = memory_batches(config, lengths, samples, per_song_batches, latent_candidates)
    for song, song_style, num_frames in zip(music, styles, lengths):
        conditioning = inputs.loop_music(song, num_frames, beats, config.beat_cap)
        seed_frames, exemplars = inputs.seeds_and_exemplars(song_style, samples, seed_clip, stored, window,
                                                            motion_exemplar)
        planned.append(SongPlan(song, song_style, num_frames, conditioning, seed_frames, exemplars))
    first = planned[0]
    distinct = len({(s.tobytes(), e.tobytes()) for s, e in zip(first.seed_frames, first.motion_exemplars)})
    if distinct < samples:
        warnings.warn(f"only {plural(distinct, 'distinct seed')} for the {samples} samples per song: the model "
                      "is deterministic, so some dances repeat (use a longer --seed-motion)", stacklevel=3)
    return Plan(planned, samples, batches)


def _frames(seconds) -> int:
    return int(round(seconds * motion.FPS))


# ---- memory ------------------------------------------------------------------------------

class MemoryModel(NamedTuple):
    """Bytes a request needs, by what holds them (float32 and int32 arrays, 4 bytes a value)."""
    output_per_frame: int     # per dance and frame: the returned frames (221) and FK joints (24 x 3)
    song_per_frame: int       # per song and frame: its looped features and beats
    device_per_frame: int     # per batch row and frame of buffer capacity: the rollout's state and inputs
    host_per_frame: int       # per batch row and frame: the arrays built around the rollout
    scratch_per_row: int      # per batch row: a step's activations (XLA's temporaries of the chunk program)

    @classmethod
    def of(cls, config, latent_candidates: int = 1) -> "MemoryModel":
        history = 2 * config.model_dim if config.use_long_history else 0  # keys and per-frame values
        music = config.music_dim + 1  # features and frames-to-next-beat
        # Measured (memory_analysis of the compiled chunk): 245 kB a row for the tiny preset's
        # sizes, 1.5 MB for the paper's, about 20x with 16 latent candidates; this bound is
        # 1.4x, 3.2x and 1.2x of those.
        scratch = 4 * config.tokens * 8 * (config.model_dim + config.ffn_dim) * max(1.0, 1.25 * latent_candidates)
        return cls(4 * (config.frame_dim + 24 * 3), 4 * music, 4 * (config.frame_dim + history + music),
                   4 * (config.frame_dim + 2 * music), int(scratch))


def buffer_frames(num_frames: int, window: int) -> int:
    """The rollout's buffer capacity for a dance of `num_frames` (steps in buckets of its chunk)."""
    steps = rollout.step_count(num_frames, window, 1)
    return rollout.buffer_capacity(-(-steps // rollout.CHUNK_STEPS) * rollout.CHUNK_STEPS, window, 1)


def available_memory() -> tuple[int, int | None]:
    """(host bytes available, accelerator bytes free or None when the rollout runs on the host)."""
    host = _proc_kilobytes("/proc/meminfo", "MemAvailable:")
    if host is None:
        host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    host = min(host, _address_space_left())
    import jax

    device = jax.devices()[0]
    if device.platform == "cpu":
        return host, None
    stats = device.memory_stats() or {}
    limit = stats.get("bytes_limit")
    return host, None if limit is None else int(limit - stats.get("bytes_in_use", 0))


def _address_space_left() -> float:
    """Bytes this process may still map under its address-space limit (ulimit -v; inf when it
    has none): a limited process is killed by it long before the machine runs out."""
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft == resource.RLIM_INFINITY:
        return float("inf")
    return max(0, soft - (_proc_kilobytes("/proc/self/status", "VmSize:") or 0))


def _proc_kilobytes(path: str, key: str) -> int | None:
    """Bytes of the `key` line ("Name:  N kB") of a /proc file, None when it has none (or no /proc)."""
    try:
        with open(path) as lines:
            for line in lines:
                if line.startswith(key):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _size(count: float) -> str:
    for unit in ("bytes", "kB", "MB", "GB", "TB"):
        if count < 1000 or unit == "TB":
            return f"{count:.0f} {unit}" if unit == "bytes" else f"{count:.1f} {unit}"
        count /= 1000


def memory_batches(config, lengths: list[int], samples: int, per_song_batches: bool, latent_candidates: int = 1,
                   available: tuple[int, int | None] | None = None) -> list[list[tuple[int, int, int]]]:
    """The rollouts of `samples` dances of each song of `lengths` frames: one for all (or one per
    song), or where that does not fit in memory, batches of as many dances as fit. UserError
    when even one dance at a time does not fit, with the estimate and the longest that fits."""
    cost, window = MemoryModel.of(config, latent_candidates), config.window
    host, device = available_memory() if available is None else available
    host, device = MEMORY_SHARE * host, None if device is None else MEMORY_SHARE * device
    dances = len(lengths) * samples
    fixed = cost.output_per_frame * samples * sum(lengths) + cost.song_per_frame * sum(lengths)
    groups = [[i] for i in range(len(lengths))] if per_song_batches else [list(range(len(lengths)))]

    def per_row(song_indices) -> tuple[int, int]:  # (host, device) bytes of one row of a batch of these songs
        capacity = buffer_frames(max(lengths[i] for i in song_indices), window)
        return cost.host_per_frame * capacity, cost.device_per_frame * capacity + cost.scratch_per_row

    def rows_that_fit(song_indices) -> float:
        row_host, row_device = per_row(song_indices)
        if device is None:
            return (host - fixed) / (row_host + row_device)
        return min((host - fixed) / row_host, device / row_device)

    fit = min(rows_that_fit(group) for group in groups)
    if fit < 1:
        longest, (row_host, row_device) = max(lengths), per_row(range(len(lengths)))
        fits = lambda frames, count: _fits(cost, count, len(lengths), frames, window, host, device)
        low, high = window, longest  # the longest equal-length dances that fit: in (low, high) or none
        while high - low > 1:
            middle = (low + high) // 2
            low, high = (middle, high) if fits(middle, samples) else (low, middle)
        most_samples = max(0, math.floor((host - cost.song_per_frame * sum(lengths) - row_host
                                          - (row_device if device is None else 0))
                                         / (cost.output_per_frame * sum(lengths))))
        if device is not None and row_device > device:
            most_samples = 0
        largest = [f"seconds={low / motion.FPS:.12g} ({plural(dances, 'dance')})" if low > window else None,
                   f"samples={most_samples} (these lengths)" if most_samples >= 1 else None]
        largest = " or ".join(text for text in largest if text) or "none: not even one shortest dance"
        room = host if device is None else min(host, device)
        raise UserError(f"{plural(dances, 'dance')} of up to {plural(longest, 'frame')} ({longest / motion.FPS:g} s) "
                        f"need{'s' if dances == 1 else ''} about {_size(fixed + row_host + row_device)} of memory and "
                        f"{_size(room / MEMORY_SHARE)} is available ({MEMORY_SHARE:.0%} of it may be planned for); "
                        f"the largest request that fits: {largest}")
    batches = []
    for group in groups:
        rows = [(song, sample) for song in group for sample in range(samples)]
        size = len(rows) if rows_that_fit(group) >= len(rows) else int(rows_that_fit(group))
        for start in range(0, len(rows), size):
            segments = []
            for song, sample in rows[start:start + size]:
                if segments and segments[-1][0] == song:
                    segments[-1] = (song, segments[-1][1], sample + 1)
                else:
                    segments.append((song, sample, sample + 1))
            batches.append(segments)
    return batches


def _fits(cost: MemoryModel, samples: int, songs: int, frames: int, window: int, host, device) -> bool:
    """Whether `songs` x `samples` dances of `frames` frames fit, rolled out one at a time."""
    fixed = (cost.output_per_frame * samples + cost.song_per_frame) * songs * frames
    capacity = buffer_frames(frames, window)
    row_device = cost.device_per_frame * capacity + cost.scratch_per_row
    if device is None:
        return fixed + cost.host_per_frame * capacity + row_device <= host
    return fixed + cost.host_per_frame * capacity <= host and row_device <= device
