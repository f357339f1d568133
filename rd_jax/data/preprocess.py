"""An AIST++ tree -> the training cache (see rd_jax.data.cache; the `preprocess` command).

Per sequence: FK joints at the 60 fps source rate, foot contacts and motion beats there,
OR-pooled to 20 fps next to the decimated frames. Per music piece: the 32 features, onsets
and beat_track beats. Work is spread over processes; every output file is written atomically
and reused on a re-run when it is complete and was made with the same settings, so an
interrupted run resumes where it stopped. Ignored sequences are skipped; sequences shorter
than a training window are kept and flagged `too_short` in the index.
"""
from __future__ import annotations

import gc
import json
import multiprocessing
import pathlib

import numpy as np

from rd_jax import skeleton
from rd_jax.data import aist, cache, files, labels, music
from rd_jax.errors import DataError
from rd_jax.progress import progress_bar


def sequence_settings(contact_threshold_m_s: float) -> dict:
    return {"version": cache.CACHE_VERSION, "contact_threshold_m_s": float(contact_threshold_m_s)}


def music_settings() -> dict:
    return {"version": cache.CACHE_VERSION, "sr": music.MUSIC_SR, "hop": music.HOP}


def compute_sequence(pkl_path, out_path, contact_threshold_m_s: float) -> None:
    """One AIST++ motion -> motions/<name>.npz: frames (T20, 221) with contacts, motion beats."""
    smpl = aist.read_smpl_motion(pkl_path)
    joints = skeleton.smpl_poses_to_joints(smpl.poses.astype(np.float64),
                                           smpl.translation.astype(np.float64))
    contacts, beats = labels.sequence_labels(joints, smpl.fps, contact_threshold_m_s)
    step = smpl.fps // 20
    poses = aist.smpl_to_frames(smpl.poses[::step], smpl.translation[::step])
    frames = np.concatenate([poses, contacts.astype(np.float32)], axis=1)
    cache.atomic_savez(out_path, frames=frames, motion_beats=beats,
                       settings=json.dumps(sequence_settings(contact_threshold_m_s)))


def compute_music(audio_path, out_path) -> None:
    """One music file -> music/<music_id>.npz: features, onsets, beat_track beats, duration."""
    analysis = music.analyze_music(audio_path)
    cache.atomic_savez(out_path, features=analysis.features, onset_frames=analysis.onset_frames,
                       beat_frames=analysis.beat_frames, duration_s=np.float64(analysis.duration_s),
                       settings=json.dumps(music_settings()))


def _run_job(job):
    kind, source, target, threshold = job
    if kind == "music":
        compute_music(source, target)
    else:
        compute_sequence(source, target, threshold)
    return kind


def _start_forkserver_deaf_to_ctrl_c() -> None:
    """Start multiprocessing's forkserver (if not yet running) with SIGINT ignored, which it and
    the workers it forks inherit: Ctrl-C at a terminal reaches every process of the group, and
    the workers would each print a KeyboardInterrupt traceback (the server one while it imports).
    This process alone is interrupted; leaving the Pool then terminates the workers quietly."""
    import signal
    import threading
    from multiprocessing import forkserver

    if threading.current_thread() is not threading.main_thread():
        forkserver.ensure_running()
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, previous)


def _remove_stale_temporaries(out_dir: pathlib.Path) -> None:
    for folder in (out_dir, out_dir / "motions", out_dir / "music"):
        for leftover in folder.glob(".*.tmp"):
            leftover.unlink(missing_ok=True)


def preprocess(aist_dir, music_dir, out_dir, *, workers: int = 1, beat_source: str = "onset",
               contact_threshold_m_s: float = labels.CONTACT_THRESHOLD_M_S,
               progress: bool = True) -> dict:
    """Build or complete the cache in `out_dir`; returns counts of what was (re)computed."""
    aist_dir, music_dir, out_dir = map(pathlib.Path, (aist_dir, music_dir, out_dir))
    music.check_beat_source(beat_source)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise DataError(f"workers must be a whole number of processes, at least 1, got {workers!r}")
    if not 0 < contact_threshold_m_s < float("inf"):  # NaN fails too
        raise DataError(f"contact threshold (--contact-threshold, contact_threshold_m_s) must be a speed in m/s above 0 "
                        f"and finite, got {contact_threshold_m_s!r}")
    if not music_dir.is_dir():
        raise DataError(f"{music_dir}: music directory not found")
    motion_files = aist.list_motion_files(aist_dir)
    splits = aist.read_splits(aist_dir)
    ignored = aist.read_ignore_list(aist_dir)
    for path in motion_files:
        try:
            aist.parse_sequence_name(path.stem)
        except DataError as error:
            raise DataError(f"{path}: {error}") from None
    kept = [path for path in motion_files if path.stem not in ignored]
    music_ids = sorted({aist.parse_sequence_name(path.stem).music_id for path in kept})
    music_files = {music_id: aist.find_music_file(music_dir, music_id) for music_id in music_ids}

    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(out_dir)
    seq_settings, mus_settings = sequence_settings(contact_threshold_m_s), music_settings()
    jobs = []
    for music_id, path in music_files.items():  # the longer jobs first, for load balance
        target = out_dir / "music" / f"{music_id}.npz"
        if not cache.is_complete(target, cache.MUSIC_KEYS, mus_settings):
            jobs.append(("music", path, target, None))
    for path in kept:
        target = out_dir / "motions" / f"{path.stem}.npz"
        if not cache.is_complete(target, cache.MOTION_KEYS, seq_settings):
            jobs.append(("sequence", path, target, contact_threshold_m_s))

    with progress_bar(total=len(jobs), enabled=progress and bool(jobs), desc="preprocess", unit="file") as bar:
        if workers > 1 and len(jobs) > 1:
            # forkserver: a fresh server imports the heavy modules once and forks the workers
            # from itself, so they start fast, and never from this process, which may have
            # started JAX's threads (forking those is unsafe)
            context = multiprocessing.get_context("forkserver")
            preload = ["rd_jax.data.preprocess"]
            if any(job[0] == "music" for job in jobs):
                # the kernels are compiled into numba's cache here, under import_librosa's lock,
                # so that the server's import of them (and its workers') only reads the cache
                music.import_librosa()
                preload.extend(music.LIBROSA_KERNEL_MODULES)
            context.set_forkserver_preload(preload)
            _start_forkserver_deaf_to_ctrl_c()
            pool, interruption = context.Pool(min(workers, len(jobs))), None
            try:
                with pool:  # leaving it (also on Ctrl-C) terminates the workers
                    for _ in pool.imap_unordered(_run_job, jobs, chunksize=1):
                        bar.update()
            except KeyboardInterrupt as interrupt:  # (or rd_jax.cli's SIGTERM, a kind of it)
                interruption = type(interrupt)
            if interruption is not None:
                # The interrupted command leaves through os._exit (rd_jax.cli.run): free the pool's
                # semaphores now, or multiprocessing's resource tracker warns about them as leaked.
                # Out here the interrupt's traceback, which holds the pool, is gone.
                del pool
                multiprocessing.active_children()  # forgets the finished workers (they hold its queues)
                gc.collect()
                raise interruption()
        else:
            for job in jobs:
                _run_job(job)
                bar.update()

    index = _build_index(out_dir, kept, music_files, splits, ignored & {p.stem for p in motion_files},
                         beat_source, contact_threshold_m_s)
    files.atomic_write_json(out_dir / cache.INDEX_NAME, index)
    computed = [job[0] for job in jobs]
    return {"sequences": len(index["sequences"]), "music": len(index["music"]),
            "computed_sequences": computed.count("sequence"), "computed_music": computed.count("music"),
            "too_short": sum(entry["too_short"] for entry in index["sequences"]),
            "ignored": len(index["ignored"])}


def _build_index(out_dir, kept, music_files, splits, ignored, beat_source, contact_threshold_m_s):
    sequences, train_frames, train_music_ids = [], [], set()
    for path in kept:
        name = path.stem
        with np.load(out_dir / "motions" / f"{name}.npz") as stored:
            frames = stored["frames"]
        entry = cache.sequence_entry(name, splits.get(name, "none"), len(frames))
        sequences.append(entry)
        if entry["split"] == "train" and not entry["too_short"]:
            train_frames.append(frames)
            train_music_ids.add(entry["music_id"])
    musics, train_features = [], []
    for music_id in music_files:
        with np.load(out_dir / "music" / f"{music_id}.npz") as stored:
            features, duration = stored["features"], float(stored["duration_s"])
        musics.append(cache.music_entry(music_id, len(features), duration))
        if music_id in train_music_ids:
            train_features.append(features)
    return {
        "version": cache.CACHE_VERSION, "fps": 20,
        "settings": {"beat_source": beat_source, "contact_threshold_m_s": float(contact_threshold_m_s),
                     "music_sr": music.MUSIC_SR, "hop": music.HOP,
                     "min_sequence_frames": cache.MIN_SEQUENCE_FRAMES},
        "sequences": sequences, "music": musics, "ignored": sorted(ignored),
        "stats": cache.feature_statistics(train_frames, train_features),
    }
