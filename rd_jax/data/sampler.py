"""Style-labelled batch sampler for unpaired (and paired) training (SPEC §3). numpy only.

One sample for a dance d of style s (W = window, N = predict, L = W + N, H = history):
  motion           L consecutive frames of d: inputs 0..W-1, targets W..L-1
  beats            frames-to-next-beat over those L frames: from d's motion beats
                   (unpaired) or from d's own music at the same time (paired)
  motion_exemplar  a random W-frame window of a random style-s dance of the split other than d
  music_exemplar   unpaired: a random W-frame window of a random style-s piece other than
                   d's own music; paired: d's own music over the input frames 0..W-1
  music_positive   a random W-frame window of a random style-s piece (unpaired: not d's own)
  music_negative   a random W-frame window of a random piece of another style
  history          up to H frames of a random style-s dance other than d ("noisy training"),
                   zero-padded at the end when that dance is shorter, with history_mask
                   marking real frames
  style            the genre index s
With `mirror`, each sample is mirrored with probability 0.5: its motion, motion exemplar and
history together (beats and music are unchanged by a reflection).
With `time_warp` = a > 0 (unpaired only; training batches, not validation), the L frames are
read from the dance played at a tempo that changes at every motion beat: each interval between
two beats lasts its length divided by exp(u), u ~ U(-a, a), drawn per sample and interval, the
frames interpolated in between (rotations projected back onto rotations, contacts of the nearer
frame) and the beats moved with it. The dance's past then no longer tells when its next accent
comes; only its frames-to-next-beat do, which a rollout takes from the music.

Exemplar, positive and negative music come from the pieces of the split's dances (paired
exemplars and beats from the dance's own piece, wherever it is in the cache). Sequences flagged too short in the cache or
shorter than L frames (or, paired, whose music is shorter) are skipped with a warning
naming them; construction raises a DataError when nothing usable remains, when a style has
a single usable dance (the exemplar and history would have to come from the target dance,
whose frames the history attention could then copy), or when unpaired sampling is impossible
(a style with a single music piece, or fewer than two styles for the triplet negative).
"""
from __future__ import annotations

import warnings

import numpy as np

from rd_jax import motion
from rd_jax.data import labels, music
from rd_jax.errors import DataError, plural

VALIDATION_SEED = 0


def empty_batch(batch_size: int, window: int, length: int, history_frames: int) -> dict:
    """Zeros in the batch layout (B = batch_size, W = window, L = length, H = history_frames):
    motion (B, L, 221), beats (B, L) int32, motion_exemplar (B, W, 221), music_exemplar /
    music_positive / music_negative (B, W, 32), history (B, H, 221), history_mask (B, H) bool
    (all False), style (B,) int32; floats are float32."""
    b, w = batch_size, window
    return {
        "motion": np.zeros((b, length, motion.FRAME_DIM), np.float32),
        "beats": np.zeros((b, length), np.int32),
        "motion_exemplar": np.zeros((b, w, motion.FRAME_DIM), np.float32),
        "music_exemplar": np.zeros((b, w, music.FEATURE_DIM), np.float32),
        "music_positive": np.zeros((b, w, music.FEATURE_DIM), np.float32),
        "music_negative": np.zeros((b, w, music.FEATURE_DIM), np.float32),
        "history": np.zeros((b, history_frames, motion.FRAME_DIM), np.float32),
        "history_mask": np.zeros((b, history_frames), bool),
        "style": np.zeros((b,), np.int32),
    }


class Sampler:
    """Seeded batches of one split of a cache Dataset (see the module docstring).

    Batches are in the layout of `empty_batch` with L = window + predict.
    """

    def __init__(self, dataset, *, split: str = "train", batch_size: int, seed: int,
                 paired: bool = False, history_frames: int = 120, mirror: bool = True,
                 window: int = motion.WINDOW, predict: int = motion.PREDICT, beat_cap: int = motion.BEAT_CAP,
                 time_warp: float = 0.0):
        if batch_size < 1 or window < 1 or predict < 1 or history_frames < 1 or beat_cap < 1:
            raise DataError("batch_size, window, predict, history_frames and beat_cap must be >= 1")
        if not 0.0 <= time_warp < 1.0:
            raise DataError(f"time_warp must be in [0, 1) (the largest |log tempo ratio|), got {time_warp}")
        if time_warp and paired:
            raise DataError("time_warp applies to unpaired training only: a paired dance's beats come from "
                            "its music, which a warp of the dance would leave behind")
        self.dataset = dataset
        self.config = {"split": split, "batch_size": int(batch_size), "paired": bool(paired),
                       "history_frames": int(history_frames), "mirror": bool(mirror),
                       "window": int(window), "predict": int(predict), "beat_cap": int(beat_cap)}
        if time_warp:  # only then, so that earlier runs' sampler states still restore
            self.config["time_warp"] = float(time_warp)
        self.time_warp = float(time_warp)
        self.window, self.length = window, window + predict
        self.history_frames, self.beat_cap = history_frames, beat_cap
        self.batch_size, self.paired, self.mirror = batch_size, paired, mirror
        self._all_music = self._music_table()
        self._music = self._music_pool(split)
        self._sequences = self._usable_sequences(split)
        self.config["sequences"] = [record.name for record in self._sequences]
        self._motion_beats = {}
        self._dances_by_style = {}
        for record in self._sequences:
            self._dances_by_style.setdefault(record.genre_index, []).append(record)
        self._check_music_coverage(self._sequences)
        self._check_other_dances(self._sequences, split)
        self._warn_if_batch_exceeds_data(split)
        self._rng = np.random.default_rng(seed)
        self._batches_drawn = 0

    # --- construction -------------------------------------------------------------------------

    def _music_table(self):
        """music_id -> (genre index, features (T, 32), frames_to_next_beat (T,)), every piece of
        the cache at least one window long."""
        use_onsets = self.dataset.info.get("beat_source", "onset") == "onset"
        table = {}
        for music_id, record in self.dataset.music.items():
            if len(record.features) >= self.window:
                events = record.onset_frames if use_onsets else record.beat_frames
                table[music_id] = (record.genre_index, record.features,
                                   music.frames_to_next_beat(events, len(record.features), self.beat_cap))
        return table

    def _music_pool(self, split):
        """The part of the music table used by the split's dances: where exemplars come from."""
        pool, too_short = {}, []
        for music_id in sorted({r.music_id for r in self.dataset.split(split)}):
            if music_id not in self.dataset.music:
                raise DataError(f"music {music_id} of split {split!r} is missing from the cache")
            if music_id in self._all_music:
                pool[music_id] = self._all_music[music_id]
            else:
                too_short.append(music_id)
        if too_short:
            warnings.warn(f"skipping music shorter than {self.window} frames: {', '.join(too_short)}")
        return pool

    def _usable_sequences(self, split):
        records = self.dataset.split(split)
        if not records:
            raise DataError(f"split {split!r} has no sequences in the cache")
        usable, skipped = [], []
        for record in records:
            frames = len(record.frames)
            if self.paired:
                own = self._all_music.get(record.music_id)
                frames = min(frames, len(own[1]) if own is not None else 0)
            (usable if frames >= self.length and not record.too_short else skipped).append(record)
        if skipped:
            warnings.warn(f"skipping {plural(len(skipped), 'sequence')} of split {split!r} shorter than "
                          f"{self.length} frames{' (or whose music is)' if self.paired else ''}: "
                          + ", ".join(r.name for r in skipped))
        if not usable:
            raise DataError(f"split {split!r} has no sequence of at least {self.length} frames")
        return usable

    def _check_music_coverage(self, sequences):
        styles_with_music = {genre for genre, _, _ in self._music.values()}
        for record in sequences:
            pieces = sorted(m for m, (g, _, _) in self._music.items() if g == record.genre_index)
            if self.paired and not self._exemplar_candidates(record):
                raise DataError(f"{record.name}: its music {record.music_id} is missing or shorter "
                                f"than {self.window} frames")
            if not self._positive_candidates(record):
                raise DataError(
                    f"style {record.genre} has {'only ' + pieces[0] if pieces else 'no music piece'}"
                    f" in split {self.config['split']!r}: "
                    + ("the triplet positive needs a piece of the same style" if self.paired else
                       f"unpaired sampling needs a style-{record.genre} piece other than the "
                       f"dance's own music ({record.name} uses {record.music_id})"))
            if not styles_with_music - {record.genre_index}:
                raise DataError(f"split {self.config['split']!r} has music of one style only: the "
                                "triplet loss needs a music piece of another style")

    def _other_dances(self, record):
        """The split's usable same-style dances other than `record`: where its motion exemplar
        and history come from, so that neither can hold the frames it must predict."""
        return [r for r in self._dances_by_style.get(record.genre_index, []) if r.name != record.name]

    def _check_other_dances(self, sequences, split):
        own = self.config["split"]
        for record in sequences:
            if self._other_dances(record):
                continue
            if split == own:
                raise DataError(f"style {record.genre} has only one usable dance in split {own!r} "
                                f"({record.name}): the motion exemplar and history must come from "
                                "another dance of the style")
            raise DataError(f"style {record.genre} of {record.name} (split {split!r}) has no usable "
                            f"dance in split {own!r}, where its motion exemplar and history come from")

    def _positive_candidates(self, record):
        """Music ids that may give `record` its triplet positive (and unpaired exemplar)."""
        return [m for m, (genre, _, _) in self._music.items()
                if genre == record.genre_index and (self.paired or m != record.music_id)]

    def _exemplar_candidates(self, record):
        """Music ids that may give `record` its music exemplar."""
        if self.paired:
            return [record.music_id] if record.music_id in self._all_music else []
        return self._positive_candidates(record)

    # --- drawing ------------------------------------------------------------------------------

    def _window(self, rng, array, length):
        start = rng.integers(0, len(array) - length + 1)
        return array[start:start + length]

    def _fill(self, batch, b, rng, record, start, warped=None):
        """Write sample b: dance `record` with its L-frame window starting at `start`, or the
        (frames, frames-to-next-beat) of `warped` (_warped_window) in its place."""
        stop = start + self.length
        if warped is not None:
            batch["motion"][b], batch["beats"][b] = warped
        else:
            batch["motion"][b] = record.frames[start:stop]
        if self.paired:
            _, own_features, own_beats = self._all_music[record.music_id]
            batch["beats"][b] = own_beats[start:stop]
            batch["music_exemplar"][b] = own_features[start:start + self.window]
        else:
            if warped is None:
                batch["beats"][b] = self._frames_to_next_motion_beat(record)[start:stop]
            exemplar_ids = self._exemplar_candidates(record)
            batch["music_exemplar"][b] = self._window(
                rng, self._music[exemplar_ids[rng.integers(len(exemplar_ids))]][1], self.window)
        positive_ids = self._positive_candidates(record)
        batch["music_positive"][b] = self._window(
            rng, self._music[positive_ids[rng.integers(len(positive_ids))]][1], self.window)
        negative_ids = [m for m, (g, _, _) in self._music.items() if g != record.genre_index]
        batch["music_negative"][b] = self._window(
            rng, self._music[negative_ids[rng.integers(len(negative_ids))]][1], self.window)
        others = self._other_dances(record)
        batch["motion_exemplar"][b] = self._window(rng, others[rng.integers(len(others))].frames, self.window)
        history_source = others[rng.integers(len(others))].frames
        valid = min(self.history_frames, len(history_source))
        batch["history"][b, :valid] = self._window(rng, history_source, valid)
        batch["history_mask"][b, :valid] = True
        batch["style"][b] = record.genre_index

    def _warped_window(self, rng, record):
        """(L, 221) frames and (L,) int32 frames-to-next-beat of `record` at a tempo that
        changes at every motion beat (see the module docstring), or None when the dance has
        fewer than two beats or its warped length is under L frames."""
        beats = np.flatnonzero(record.motion_beats)
        last = len(record.frames) - 1
        if len(beats) < 2:
            return None
        rates = np.exp(rng.uniform(-self.time_warp, self.time_warp, len(beats) - 1))
        warped_beats = beats[0] + np.concatenate([[0.0], np.cumsum(np.diff(beats) / rates)])
        # the knots map warped time to the dance's time; before the first and after the last beat at tempo 1
        warped_knots = np.concatenate([[0.0], warped_beats, [warped_beats[-1] + last - beats[-1]]])
        source_knots = np.concatenate([[0.0], beats, [last]]).astype(np.float64)
        span = int(np.floor(warped_knots[-1])) + 1
        if span < self.length:
            return None
        start = int(rng.integers(0, span - self.length + 1))
        source = np.interp(start + np.arange(self.length), warped_knots, source_knots)
        lower = np.minimum(np.floor(source).astype(np.int64), last)
        upper = np.minimum(lower + 1, last)
        weight = (source - lower)[:, None]
        frames = (1.0 - weight) * record.frames[lower] + weight * record.frames[upper]
        frames = motion.rigid_frames(frames)
        nearer = np.where(weight[:, 0] < 0.5, lower, upper)
        frames[:, motion.CONTACTS] = record.frames[nearer, motion.CONTACTS]
        moved = np.round(warped_beats).astype(np.int64) - start
        return frames.astype(np.float32), music.frames_to_next_beat(moved[moved >= 0], self.length, self.beat_cap)

    def _frames_to_next_motion_beat(self, record):
        if record.name not in self._motion_beats:
            self._motion_beats[record.name] = music.frames_to_next_beat(
                np.flatnonzero(record.motion_beats), len(record.frames), self.beat_cap)
        return self._motion_beats[record.name]

    @staticmethod
    def _mirror(batch, flips):
        """Mirror the motion, motion exemplar and history of the samples where flips is True."""
        if flips.any():
            for key in ("motion", "motion_exemplar", "history"):  # zero padding mirrors to zero
                batch[key][flips] = labels.mirror_frames(batch[key][flips])
        return batch

    def _warn_if_batch_exceeds_data(self, split):
        """A warning naming the sizes when one batch holds more samples than the split has
        non-overlapping L-frame windows: samples are drawn with replacement, so such a batch
        repeats (nearly) the same windows, for the memory and time of a large batch."""
        windows = sum(self._max_start(record) // self.length + 1 for record in self._sequences)
        if self.batch_size > windows:
            warnings.warn(f"batch_size={self.batch_size} is larger than the data: split {split!r} holds "
                          f"{plural(len(self._sequences), 'usable dance')} with "
                          f"{plural(windows, 'non-overlapping window')} of {self.length} frames, so every batch "
                          f"repeats windows; a batch of at most {windows} uses the data as well", stacklevel=3)

    def _max_start(self, record):
        frames = len(record.frames)
        if self.paired:
            frames = min(frames, len(self._all_music[record.music_id][1]))
        return frames - self.length

    def next_batch(self) -> dict:
        """The next training batch: a dict of numpy arrays (layout in the module docstring)."""
        rng = self._rng
        batch = empty_batch(self.batch_size, self.window, self.length, self.history_frames)
        for b in range(self.batch_size):
            record = self._sequences[rng.integers(len(self._sequences))]
            start = int(rng.integers(0, self._max_start(record) + 1))
            warped = self._warped_window(rng, record) if self.time_warp else None
            self._fill(batch, b, rng, record, start, warped)
        flips = rng.random(self.batch_size) < 0.5 if self.mirror else np.zeros(self.batch_size, bool)
        self._batches_drawn += 1
        return self._mirror(batch, flips)

    def state(self) -> dict:
        """JSON-serialisable position of the sampler (its RNG state and batch count)."""
        generator = self._rng.bit_generator.state
        return {"config": self.config, "batches_drawn": self._batches_drawn,
                "bit_generator": generator["bit_generator"],
                "rng": {k: str(v) for k, v in generator["state"].items()},
                "has_uint32": int(generator["has_uint32"]), "uinteger": str(generator["uinteger"])}

    def restore(self, state: dict) -> None:
        """Continue exactly where the sampler that produced `state` was."""
        if state.get("config") != self.config:
            raise DataError("sampler state was saved with a different configuration or dataset: "
                            f"{state.get('config')} vs {self.config}")
        self._rng.bit_generator.state = {
            "bit_generator": state["bit_generator"],
            "state": {k: int(v) for k, v in state["rng"].items()},
            "has_uint32": int(state["has_uint32"]), "uinteger": int(state["uinteger"])}
        self._batches_drawn = int(state["batches_drawn"])

    def check_validation_split(self, split: str = "val") -> list:
        """The usable dances of `split` that validation_batches draws from; DataError (before
        any batch is drawn) when the split cannot be validated on: no usable dance, or one
        whose music exemplar, triplet or motion exemplar this sampler cannot provide."""
        sequences = self._usable_sequences(split)
        self._check_music_coverage(sequences)
        self._check_other_dances(sequences, split)
        return sequences

    def validation_batches(self, split: str = "val", batch_size: int | None = None):
        """Deterministic batches (fixed seed, no mirroring) over the dances of `split`.

        Every usable dance contributes its non-overlapping L-frame windows from frame 0.
        Motion exemplars and history come from this sampler's split (its same-style dances,
        never the validated dance itself), so `split` may hold a single dance of a style;
        music exemplars from this sampler's pool (unpaired: never the dance's own piece) or,
        paired, from the dance's own music, which need not be in the pool.
        The last batch may be smaller.
        """
        batch_size = batch_size or self.batch_size
        sequences = self.check_validation_split(split)
        rng = np.random.default_rng(VALIDATION_SEED)
        windows = [(r, start) for r in sequences for start in range(0, self._max_start(r) + 1, self.length)]
        for first in range(0, len(windows), batch_size):
            chunk = windows[first:first + batch_size]
            batch = empty_batch(len(chunk), self.window, self.length, self.history_frames)
            for b, (record, start) in enumerate(chunk):
                self._fill(batch, b, rng, record, start)
            yield batch


def training_sampler(dataset, *, validation_split: str = "val", **options) -> Sampler:
    """The Sampler of the train split (options as Sampler's) with `validation_split` checked
    too, so that every split a training run reads is refused up front: DataError."""
    sampler = Sampler(dataset, split="train", **options)
    try:
        sampler.check_validation_split(validation_split)
    except DataError as error:
        raise DataError(f"cannot validate on split {validation_split!r}: {error}") from None
    return sampler
