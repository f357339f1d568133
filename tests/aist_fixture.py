"""A small synthetic AIST++ tree for end-to-end tests, written in well under a second.

Layout written by `build_aist_fixture(root)` (defaults):

    root/aist/motions/<name>.pkl        19 motions, AIST++ names, 60 fps SMPL poses
    root/aist/splits/crossmodal_train.txt   12 names + the ignored one + the short one
    root/aist/splits/crossmodal_val.txt     3 names (one per genre)
    root/aist/splits/crossmodal_test.txt    3 names (one per genre)
    root/aist/ignore_list.txt           1 name (a train name), written with a trailing space
    root/music/<music_id>.wav           6 click tracks, 8 s, 22050 Hz mono 16-bit

Genres BR, PO and HO with two music pieces each (mBR0 mBR1, mPO0 mPO1, mHO4 mHO5), clicking
from t = 0 at the AIST++ tempo of the music id (80 + 10 d BPM, House 110 + 5 d); the click
pitch differs per piece (600 Hz + 400 Hz per genre + 150 Hz per piece), so no two pieces
have the same features. For every piece there
are three dances (ch01..ch03, dancer d0<k>): ch01 and ch02 in train, ch03 in val (music
index 0/4) or test (music index 1/5). Dances are 4.5 to 6.5 s long. One extra train dance
(mBR1, ch04) is in the ignore list, and one (mPO1, ch05) lasts 2 s (40 frames at 20 fps),
shorter than a 47-frame training window.

Poses are smooth: between random key poses placed on the music's beats the pose eases in and
out (cosine), so each dance slows to a stop on every beat. `smpl_scaling` is about 90 (as in
AIST++) and the stored `smpl_trans` is world translation times scaling.
"""
from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import soundfile

from rd_jax.data import aist

FIXTURE_MUSIC = {"BR": ("mBR0", "mBR1"), "PO": ("mPO0", "mPO1"), "HO": ("mHO4", "mHO5")}
MUSIC_SECONDS = 8.0
WAV_RATE = 22050


@dataclasses.dataclass(frozen=True)
class AistFixture:
    aist_dir: pathlib.Path
    music_dir: pathlib.Path
    splits: dict          # split -> list of names (train includes the ignored and short names)
    ignored: tuple        # names in ignore_list.txt
    short: tuple          # names shorter than a training window
    scaling: dict         # name -> smpl_scaling used
    music_ids: tuple

    def motion_path(self, name: str) -> pathlib.Path:
        return self.aist_dir / "motions" / f"{name}.pkl"


def click_track(bpm: float, seconds: float = MUSIC_SECONDS, rate: int = WAV_RATE,
                pitch_hz: float = 1000.0, channels: int = 1) -> np.ndarray:
    """Decaying sine clicks on every beat from t = 0: (N,) or (N, channels) float32."""
    samples = np.zeros(int(round(seconds * rate)), dtype=np.float32)
    click_len = int(0.03 * rate)
    t = np.arange(click_len) / rate
    click = 0.8 * np.sin(2 * np.pi * pitch_hz * t) * np.exp(-t / 0.008)
    for beat_time in np.arange(0.0, seconds, 60.0 / bpm):
        start = int(round(beat_time * rate))
        end = min(start + click_len, len(samples))
        samples[start:end] += click[: end - start]
    return samples if channels == 1 else np.repeat(samples[:, None], channels, axis=1)


def beat_stopping_motion(rng, num_frames: int, bpm: float, fps: int = 60):
    """Smooth SMPL motion that comes to rest on every beat.

    Returns (poses (N, 72), world translation (N, 3)) float32 at `fps`.
    """
    beat_frames = np.arange(0.0, num_frames + fps, fps * 60.0 / bpm)
    keys = len(beat_frames)
    key_poses = rng.normal(0.0, 0.25, size=(keys, 72))
    key_poses[:, :3] = np.stack([np.zeros(keys), rng.uniform(-0.6, 0.6, keys), np.zeros(keys)], -1)
    key_trans = np.cumsum(rng.normal(0.0, 0.05, size=(keys, 3)) * [1, 0, 1], axis=0) + [0, 0.95, 0]
    t = np.arange(num_frames, dtype=np.float64)
    segment = np.clip(np.searchsorted(beat_frames, t, side="right") - 1, 0, keys - 2)
    phase = (t - beat_frames[segment]) / (beat_frames[segment + 1] - beat_frames[segment])
    ease = (0.5 - 0.5 * np.cos(np.pi * phase))[:, None]
    poses = key_poses[segment] * (1 - ease) + key_poses[segment + 1] * ease
    trans = key_trans[segment] * (1 - ease) + key_trans[segment + 1] * ease
    return poses.astype(np.float32), trans.astype(np.float32)


def build_aist_fixture(root, seed: int = 0) -> AistFixture:
    """Write the tree described in the module docstring under `root`; returns its description."""
    root = pathlib.Path(root)
    aist_dir, music_dir = root / "aist", root / "music"
    (aist_dir / "motions").mkdir(parents=True, exist_ok=True)
    (aist_dir / "splits").mkdir(parents=True, exist_ok=True)
    music_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    splits = {"train": [], "val": [], "test": []}
    scaling, ignored, short = {}, [], []
    dancer = 0

    def add(genre, music_id, choreography, seconds, split):
        nonlocal dancer
        name = f"g{genre}_sBM_cAll_d{dancer % 30 + 1:02d}_{music_id}_ch{choreography:02d}"
        dancer += 1
        poses, trans = beat_stopping_motion(rng, int(round(seconds * 60)), aist.music_tempo(music_id))
        scaling[name] = float(rng.uniform(85.0, 95.0))
        aist.write_motion_pkl(aist_dir / "motions" / f"{name}.pkl", poses, trans, scaling[name])
        splits[split].append(name)
        return name

    for genre, music_ids in FIXTURE_MUSIC.items():
        for position, music_id in enumerate(music_ids):
            pitch = 600.0 + 400.0 * list(FIXTURE_MUSIC).index(genre) + 150.0 * position
            soundfile.write(music_dir / f"{music_id}.wav",
                            click_track(aist.music_tempo(music_id), pitch_hz=pitch),
                            WAV_RATE, subtype="PCM_16")
            for choreography in (1, 2):
                add(genre, music_id, choreography, rng.uniform(4.5, 6.5), "train")
            add(genre, music_id, 3, rng.uniform(4.5, 6.5), "val" if position == 0 else "test")
    ignored.append(add("BR", "mBR1", 4, 5.0, "train"))
    short.append(add("PO", "mPO1", 5, 2.0, "train"))

    for split, names in splits.items():
        (aist_dir / "splits" / f"crossmodal_{split}.txt").write_text("".join(f"{n}\n" for n in names))
    (aist_dir / "ignore_list.txt").write_text("".join(f"{n} \n" for n in ignored))
    music_ids = tuple(m for ids in FIXTURE_MUSIC.values() for m in ids)
    return AistFixture(aist_dir, music_dir, {k: list(v) for k, v in splits.items()},
                       tuple(ignored), tuple(short), scaling, music_ids)
