"""Stored style seeds: a few seed clips and motion style exemplars of the model's window per genre.

Training writes `<workdir>/style_seeds.npz` from the training split once at the start of a
run, so generation can condition on a genre without the training data at hand. Generation
takes the stored exemplars as motion style exemplars under RolloutConfig.motion_exemplar
"style_dance"; under "seed" (the paper) each seed is its own exemplar and they are not read.

File contents (N clips in all, grouped by genre in GENRES order):
  seed_frames       (N, W, 221) float32  seed clips (the first W frames of a dance)
  exemplar_frames   (N, W, 221) float32  motion style exemplars, each from another dance of
                                         the same genre when the genre has one
  genre             (N,) str             genre code of clip i
  seed_source, exemplar_source (N,) str  sequence names; seed_start, exemplar_start (N,) int
  contact_threshold_m_s ()               the cache's contact threshold (for user seeds)
"""
from __future__ import annotations

import dataclasses
import pathlib
from typing import NamedTuple

import numpy as np

from rd_jax import motion
from rd_jax.errors import UserError
from rd_jax.data import aist
from rd_jax.data.cache import atomic_savez
from rd_jax.data.labels import CONTACT_THRESHOLD_M_S

STYLE_SEEDS_FILE = "style_seeds.npz"
SEEDS_PER_GENRE = 4
_KEYS = ("seed_frames", "exemplar_frames", "genre", "seed_source", "seed_start", "exemplar_source",
         "exemplar_start", "contact_threshold_m_s")


@dataclasses.dataclass(frozen=True)
class StyleSeeds:
    seed_frames: np.ndarray      # (N, W, 221) float32
    exemplar_frames: np.ndarray  # (N, W, 221) float32
    genre: np.ndarray            # (N,) str
    seed_source: np.ndarray      # (N,) str
    seed_start: np.ndarray       # (N,) int64
    exemplar_source: np.ndarray  # (N,) str
    exemplar_start: np.ndarray   # (N,) int64
    contact_threshold_m_s: float

    @property
    def genres(self) -> list[str]:
        """Genre codes present, in GENRES order."""
        return [code for code in aist.GENRES if code in set(self.genre.tolist())]

    def for_genre(self, code: str) -> tuple[np.ndarray, np.ndarray]:
        """(seeds (K, W, 221), exemplars (K, W, 221)) of one genre; UserError if it has none."""
        chosen = self.genre == code
        if not chosen.any():
            raise UserError(f"no stored style seeds for style {code!r}; this checkpoint's data has "
                            f"{', '.join(self.genres) or 'none'}")
        return self.seed_frames[chosen], self.exemplar_frames[chosen]


class StyleChoice(NamedTuple):
    style: str        # genre code to dance in
    note: str | None  # one line for the user when the song's own style was not available, else None


def choose_style(requested: str | None, song, available: list[str], song_style: str | None = None) -> StyleChoice:
    """The genre a song dances in: the one rule of `generate`, `demo` and rd_jax.generate.

    1. `requested` (a genre code or name), when given;
    2. else the song's own style, when `available` has it: `song_style` (a bundled clip's), else
       the genre of the AIST++ music id the file is named after (mBR0.wav -> BR);
    3. else the model's first style, `available[0]`, with a note that says so and how to
       choose another.
    song: the song's path or name. available: genre codes with stored seeds, GENRES order, not empty.
    """
    if requested is not None:
        return StyleChoice(aist.parse_style(requested), None)
    own = song_style if song_style is not None else aist.music_file_genre(song)
    if own in available:
        return StyleChoice(own, None)
    first = available[0]
    why = ("its name is not an AIST++ music id (such as mBR0.wav)" if own is None else
           f"the model has no stored seeds of its style {own} ({aist.GENRE_NAMES[aist.genre_index(own)]})")
    return StyleChoice(first, f"{pathlib.Path(song).name}: {why}; dancing in the model's first style, {first} "
                              f"({aist.GENRE_NAMES[aist.genre_index(first)]}); choose another with --style "
                              f"({', '.join(available)})")


def _exemplar_start(num_frames: int, window: int) -> int:
    # the middle of a dance: in full swing, past the opening pose most AIST++ dances start from
    return (num_frames - window) // 2


def save_style_seeds(dataset, path, per_genre: int = SEEDS_PER_GENRE, window: int = motion.WINDOW,
                     seed_as_exemplar: bool = False) -> pathlib.Path:
    """Pick seeds and exemplars from `dataset` (rd_jax.data.cache.Dataset) and write them to `path`.

    Per genre, the first `per_genre` usable training dances (not flagged too short, at least
    `window` frames, index order) each give a seed clip: their first `window` frames, as the
    evaluation protocols seed with the opening of a dance. The next usable dance of the genre
    gives that seed's exemplar, a `window`-frame window from its middle, so a seed and its
    exemplar come from different dances when the genre has two; with `seed_as_exemplar` the
    seed is its own exemplar (the release's inference convention). Deterministic: the same
    cache always gives the same file.
    """
    path = pathlib.Path(path)
    rows = {key: [] for key in _KEYS[:-1]}
    for code in aist.GENRES:
        usable = [record for record in dataset.split("train")
                  if record.genre == code and not record.too_short and len(record.frames) >= window]
        for i, record in enumerate(usable[:per_genre]):
            partner = record if seed_as_exemplar else usable[(i + 1) % len(usable)]
            start = 0 if seed_as_exemplar else _exemplar_start(len(partner.frames), window)
            rows["seed_frames"].append(record.frames[:window])
            rows["exemplar_frames"].append(partner.frames[start:start + window])
            rows["genre"].append(code)
            rows["seed_source"].append(record.name)
            rows["seed_start"].append(0)
            rows["exemplar_source"].append(partner.name)
            rows["exemplar_start"].append(start)
    if not rows["genre"]:
        raise ValueError(f"the training split has no dance of at least {window} frames to store as a style seed")
    arrays = {key: np.asarray(values) for key, values in rows.items()}
    arrays["seed_frames"] = arrays["seed_frames"].astype(np.float32)
    arrays["exemplar_frames"] = arrays["exemplar_frames"].astype(np.float32)
    threshold = dataset.info.get("contact_threshold_m_s", CONTACT_THRESHOLD_M_S)
    atomic_savez(path, contact_threshold_m_s=np.float64(threshold), **arrays)
    return path


def missing_seeds_error(path) -> UserError:
    """The error for a workdir without stored style seeds at `path`."""
    return UserError(f"{path}: no stored style seeds (written by `python -m rd_jax train`); "
                     "pass --seed-motion instead")


def load_style_seeds(path) -> StyleSeeds:
    """Read a file written by save_style_seeds; UserError naming it when missing or malformed."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise missing_seeds_error(path)
    try:
        with np.load(path, allow_pickle=False) as stored:
            missing = [key for key in _KEYS if key not in stored.files]
            if missing:
                raise UserError(f"{path}: not a style seed file (missing {', '.join(missing)})")
            arrays = {key: stored[key] for key in _KEYS}
    except UserError:
        raise
    except Exception as error:  # truncated or foreign files raise many types
        raise UserError(f"{path}: unreadable style seed file ({type(error).__name__}: {error})") from None
    count = len(arrays["genre"])
    for key in ("seed_frames", "exemplar_frames"):
        shape = arrays[key].shape
        if len(shape) != 3 or shape[0] != count or shape[2] != motion.FRAME_DIM or not np.isfinite(arrays[key]).all():
            raise UserError(f"{path}: {key} must be finite (N={count}, W, {motion.FRAME_DIM}), got {shape}")
    return StyleSeeds(arrays["seed_frames"].astype(np.float32), arrays["exemplar_frames"].astype(np.float32),
                      arrays["genre"].astype(str), arrays["seed_source"].astype(str),
                      arrays["seed_start"].astype(np.int64), arrays["exemplar_source"].astype(str),
                      arrays["exemplar_start"].astype(np.int64), float(arrays["contact_threshold_m_s"]))
