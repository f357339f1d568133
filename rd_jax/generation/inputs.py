"""What generation conditions on: seed motion clips and per-song music features and beats.

A seed clip arrives as (T, 219) frame vectors at any rate (rd_jax.export.motion_files reads
them from .npy, .pkl or .bvh files). Rates that are a multiple of 20 fps are decimated like
the training data, with foot contacts computed at the source rate (rd_jax.data.labels);
other rates are interpolated to 20 fps first and labelled there.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data import labels, music
from rd_jax.errors import UserError, plural
from rd_jax.rollout_config import MOTION_EXEMPLARS



def _labelling_rate(pose, fps: float) -> tuple[np.ndarray, float, int]:
    """(T, 219) frame vectors at `fps` -> (frames, their rate, step to 20 fps): a whole multiple of
    20 fps is kept (contacts are labelled there, as in training, then every step-th frame
    kept), any other rate is interpolated to 20 fps (step 1)."""
    ratio = fps / motion.FPS
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        return motion.resample(pose, fps, motion.FPS), float(motion.FPS), 1  # the caller projects rotations back
    return pose, fps, int(round(ratio))


def _labelled(pose, fps: float, step: int, contact_threshold_m_s: float) -> np.ndarray:
    """Frame vectors at a labelling rate (_labelling_rate) -> (T20, 221) float32 with contacts."""
    root, rotations, _ = motion.unpack_frames(pose)
    rotations = skeleton.orthonormalize(rotations)
    joints = skeleton.forward_kinematics(rotations, root)
    contacts, _ = labels.sequence_labels(joints, fps, contact_threshold_m_s)
    frames = motion.pack_frames(root[::step], rotations[::step], contacts.astype(np.float64))
    return frames.astype(np.float32)


def seed_clip(pose, fps: float, name, contact_threshold_m_s: float = labels.CONTACT_THRESHOLD_M_S,
              min_frames: int = motion.WINDOW) -> np.ndarray:
    """(T, 219) finite frame vectors at `fps` -> (T20, 221) float32 frames at 20 fps, T20 >= min_frames.

    Raises UserError naming `name` (the file) when the blocks are not rotations or the clip
    has fewer than `min_frames` frames at 20 fps (checked before any labelling, which needs
    a few frames).
    """
    motion.check_rotation_blocks(name, pose)
    at_labelling_rate, labelling_fps, step = _labelling_rate(np.asarray(pose, dtype=np.float64), fps)
    frames_at_20fps = -(-len(at_labelling_rate) // step)
    if frames_at_20fps < min_frames:
        source = "" if fps == motion.FPS else f" ({len(pose)} at {fps:g} fps)"
        raise UserError(f"{name}: seed motion has {plural(frames_at_20fps, 'frame')} at {motion.FPS} fps{source}; "
                        f"at least {min_frames} are needed")
    return _labelled(at_labelling_rate, labelling_fps, step, contact_threshold_m_s)


def seed_windows(frames, count: int, window: int = motion.WINDOW) -> np.ndarray:
    """(T, F) clip -> (count, window, F): windows starting at `count` evenly spaced frames of
    [0, T - window] (all at 0 when T == window), so sample i of a song gets seed window i."""
    frames = np.asarray(frames)
    starts = np.round(np.linspace(0, len(frames) - window, count)).astype(int) if count > 1 else np.zeros(1, int)
    return np.stack([frames[start:start + window] for start in starts])


def seeds_and_exemplars(style, samples: int, seed_clip, stored, window: int,
                        motion_exemplar: str = "style_dance") -> tuple[np.ndarray, np.ndarray]:
    """(seeds (N, W, 221), motion exemplars (N, W, 221)) of one song's N = `samples` dances.

    Sample i's seed is, with a `seed_clip` (T, 221), the i-th of N evenly spaced W-frame
    windows of it; without, stored seed i (mod K) of `style`. Its motion style exemplar
    (`motion_exemplar`, rd_jax.rollout_config.MOTION_EXEMPLARS):
    - "seed": the seed itself (the paper's "fixed seed motion as the motion style exemplar");
    - "style_dance": a window of another training dance of `style`: with a `seed_clip` the
      stored exemplar i (mod K) of `style`, without it the stored exemplar of seed i; a
      `seed_clip` with no `style` has no stored exemplar to take and is its own.
    `stored`: rd_jax.data.seeds.StyleSeeds (UserError for a style it has no seed of; not read
    for a `seed_clip` that is its own exemplar).
    """
    if motion_exemplar not in MOTION_EXEMPLARS:
        raise ValueError(f"motion_exemplar must be one of {MOTION_EXEMPLARS}, got {motion_exemplar!r}")
    if seed_clip is not None:
        seed_frames = seed_windows(seed_clip, samples, window)
        if style is None or motion_exemplar == "seed":
            return seed_frames, seed_frames
        _, exemplars = stored.for_genre(style)
        return seed_frames, exemplars[np.arange(samples) % len(exemplars)]
    stored_seeds, exemplars = stored.for_genre(style)
    chosen = np.arange(samples) % len(stored_seeds)
    if motion_exemplar == "seed":
        return stored_seeds[chosen], stored_seeds[chosen]
    return stored_seeds[chosen], exemplars[chosen]


class SongConditioning(NamedTuple):
    features: np.ndarray             # (T, 32) float32 music features, looped to T frames
    frames_to_next_beat: np.ndarray  # (T,) int32, from the looped beat events
    song_frames: int                 # frames of one pass of the song


def loop_music(analysis: music.MusicAnalysis, num_frames: int, beat_source: str, beat_cap: int) -> SongConditioning:
    """Features and frames-to-next-beat of a song repeated end to end, cut to `num_frames`.

    The beat events (`beat_source`: "onset" or "beat_track") are repeated with the features,
    so the countdown runs on across a loop point instead of hitting the cap at the song's end.
    """
    features = np.asarray(analysis.features, dtype=np.float32)
    song_frames = len(features)
    events = analysis.onset_frames if beat_source == "onset" else analysis.beat_frames
    repeats = -(-num_frames // song_frames)
    looped_events = (np.asarray(events)[None, :] + song_frames * np.arange(repeats)[:, None]).ravel()
    looped_features = np.tile(features, (repeats, 1))[:num_frames]
    beats = music.frames_to_next_beat(looped_events, num_frames, beat_cap)
    return SongConditioning(looped_features, beats, song_frames)
