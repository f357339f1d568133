"""Scoring generated dances against ground truth under a protocol: FID_k, FID_g, Dist_k,
Dist_g, BeatAlign, Acc_S (rd_jax.api.evaluate and the `evaluate` command).

The protocol fixes fps, crop, zero start and beat detector; it is stored with every result.
"""
from __future__ import annotations

import os
import pathlib
import warnings
import zipfile
from typing import NamedTuple

import numpy as np

from rd_jax.data import aist, files
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import features, inputs, long_dance, metrics, protocols
from rd_jax.export import motion_files
from rd_jax.progress import progress_bar

GT_SPLIT_CHOICES = ("protocol", "train", "val", "test", "all")


class GroundTruth(NamedTuple):
    """The ground-truth dances scored against: one file per dance."""
    files: list        # [pathlib.Path]
    unscored: list     # [pathlib.Path] other formats of the same dances (a folder only)
    description: str   # which set, e.g. "the train split of data/aistpp less the 28 dances of its ignore list; ..."


def ground_truth(gt, gt_split, protocol, joints_fps=None) -> GroundTruth:
    """GT motion files: every dance of a directory (inputs.dances_in; joints_fps: the rate of
    its joint files without a sidecar), or an AIST++ split minus the ignore list, each name once."""
    if gt_split is None:
        dances = inputs.dances_in(gt, protocol.fps, joints_fps)
        return GroundTruth(dances.files, dances.unscored,
                           f"the motion files in {gt}{_published_set_note(protocol, None)}")
    if gt_split == "protocol":
        if protocol.gt_splits is None:
            raise UserError(f"protocol {protocol.name} has no AIST++ split for its GT ({protocol.gt_set}); "
                            "pass --gt DIR of files or a named --gt-split")
        splits = protocol.gt_splits
    else:
        splits = aist.SPLITS if gt_split == "all" else (gt_split,)
    ignored = aist.read_ignore_list(gt)
    listed = list(dict.fromkeys(name for split in splits for name in aist.read_split(gt, split)))
    names = [name for name in listed if name not in ignored]
    files = [pathlib.Path(gt) / "motions" / f"{name}.pkl" for name in names]
    missing = [str(path) for path in files if not path.is_file()]
    if missing:
        raise UserError(f"{len(missing)} GT motions of the split are missing, e.g. {missing[0]}")
    description = (f"the {' + '.join(splits)} split{'s' if len(splits) > 1 else ''} of {gt} less the "
                   f"{plural(len(listed) - len(names), 'dance')} of its ignore list{_published_set_note(protocol, splits)}")
    return GroundTruth(files, [], description)


def inputs_record(pred_source: str, generated: inputs.DanceFiles, reference: GroundTruth) -> dict:
    """What a result scored: per side its source, the number of dances and the files not
    scored (other formats of the same dances)."""
    def side(source, files, unscored):
        return {"source": source, "dances": len(files), "unscored_files": [str(path) for path in unscored]}

    return {"generated": side(pred_source, generated.files, generated.unscored),
            "ground_truth": side(reference.description, reference.files, reference.unscored)}


def _published_set_note(protocol, splits) -> str:
    """How GT of these AIST++ splits (None: a folder) relates to the GT of the protocol's
    published numbers."""
    if protocol.gt_splits is None:
        return ""
    if splits is None:
        return f"; the protocol's published numbers use {protocol.gt_set}"
    if tuple(splits) == protocol.gt_splits:
        return "; the protocol's GT splits"
    return f"; not the protocol's GT splits ({protocol.gt_set})"


def _shorter_than_crop(protocol, dances, joints) -> list[str]:
    """Names of the dances shorter than the protocol's scored crop (they are scored on the
    frames they have), with one warning about them. joints: (T_i, 24, 3) per dance."""
    start, stop = protocol.score_range
    lengths = {dance.name: len(frames) for dance, frames in zip(dances, joints)}
    short = sorted(name for name, length in lengths.items() if stop is not None and length < stop)
    if short:
        shortest = min(short, key=lengths.get)
        warnings.warn(f"generated dances shorter than the {stop} frames protocol {protocol.name} scores "
                      f"([{start}:{stop}] at {protocol.fps} fps), so scored on fewer frames: {len(short)} of "
                      f"{len(dances)} (shortest: {shortest}, {plural(lengths[shortest], 'frame')})")
    return short


def _music_beats_for(dances, music_dir, fps) -> dict:
    """music id -> beat one-hot for every dance's music; fails before any scoring if one is missing."""
    beats = {}
    for dance in dances:
        music_id = inputs.music_id_of(dance)
        if music_id not in beats:
            try:
                beats[music_id] = inputs.load_music_beats(music_dir, music_id, fps)
            except UserError as error:
                raise UserError(f"no usable music for {dance.name} (music id {music_id}): {error}") from None
    return beats


def warn_unknown_rates(files, side: str, flag: str | None, fps, joints_fps=None) -> list:
    """One warning when joint files among `files` store no rate (no sidecar) and none was
    given (with `flag`; None: a command without one): they are read at the protocol's `fps`.
    -> those files."""
    unknown = [] if joints_fps is not None else inputs.unknown_rate_files(files)
    if unknown:
        sidecar = motion_files.joints_sidecar(unknown[0]).name
        remedy = (f"pass {flag} N to give their rate" if flag else
                  f"write a sidecar like {sidecar} holding {{\"fps\": N}} beside each to give their rate")
        warnings.warn(f"{plural(len(unknown), side + ' joint file')} store{'s' if len(unknown) == 1 else ''} no "
                      f"frame rate (e.g. {unknown[0]}, with no {sidecar} beside it): read at the protocol's "
                      f"{fps} fps; {remedy}" + (" (rd_jax generate wrote 20 fps)" if side == "generated" else ""))
    return unknown


def check_covariance_sizes(gt_features, name: str, label: str, generated_features=None) -> str | None:
    """A warning (returned and issued) when the GT's covariance of these features cannot be
    estimated: fewer dances than features plus one (rank-deficient np.cov), or features
    constant over the GT (zero spread, which the normalisation divides by) where the generated
    set (when given) has other values. gt_features (M, D), generated_features (N, D)."""
    gt_features = np.asarray(gt_features, dtype=np.float64)
    count, dimension = gt_features.shape
    problems = []
    if count <= dimension:
        problems.append(f"{plural(count, 'ground-truth dance')} for {dimension} features (a covariance needs "
                        f"more than {dimension}; its rank here is at most {count - 1})")
    constant = np.ptp(gt_features, axis=0) == 0
    if generated_features is not None:
        constant &= np.any(np.asarray(generated_features, dtype=np.float64) != gt_features[:1], axis=0)
    if constant.any():
        problems.append(f"{int(constant.sum())} of the {dimension} features constant over the ground truth (zero "
                        "spread)" + (" but not over the generated dances" if generated_features is not None else ""))
    if not problems:
        return None
    message = (f"{name} cannot be estimated reliably from these sets: {' and '.join(problems)}; it may come out "
               f"huge or meaningless (use a larger ground-truth set, e.g. the protocol's GT split) [{label}]")
    warnings.warn(message)
    return message


class BeatAlignReport(NamedTuple):
    """A generated dance's BeatAlign with its chance level and the music beats' tempo."""
    score: float              # BeatAlign against the song's beats
    shifted: float            # against the same beats shifted by a random 0.2-0.8 of a period
    tempo_bpm: float | None   # of the music beats (60 s over the median beat period)
    music_beats: int          # beats in the scored frames


def beat_align_with_baseline(protocol, joints, music_beats, shifts: int = long_dance.SHIFTS,
                             seed: int = long_dance.SHIFT_SEED) -> BeatAlignReport:
    """beat_align of (T, 24, 3) joints against the (T',) music-beat one-hot under `protocol`,
    beside its shifted-beat baseline (rd_jax.evaluation.long_dance.shifted_beat_baseline, a
    fixed seed) and the tempo of the beats: what every printed or stored BeatAlign of a
    generated dance comes with."""
    music_beats = np.asarray(music_beats, dtype=bool)
    beat_frames = np.flatnonzero(music_beats)
    score = lambda frames: beat_align(protocol, joints, inputs.beat_frames_to_onehot(frames, len(music_beats)))
    start, _ = protocol.score_range
    scored = int(music_beats[start:start + len(protocols.crop(joints, protocol.score_range))].sum())
    return BeatAlignReport(beat_align(protocol, joints, music_beats),
                           long_dance.shifted_beat_baseline(score, beat_frames, len(music_beats), shifts, seed),
                           long_dance.tempo_bpm(beat_frames, protocol.fps), scored)


def baseline_text(report: BeatAlignReport) -> str:
    """The chance level and tempo of a BeatAlignReport as printed beside its score."""
    tempo = "n/a" if report.tempo_bpm is None else f"{report.tempo_bpm:.1f}"
    return (f"vs {report.shifted:.3f} with the music beats shifted by a random {long_dance.SHIFT_RANGE[0]:g}-"
            f"{long_dance.SHIFT_RANGE[1]:g} of a beat period (chance level); the beat detector's tempo {tempo} BPM")


def beat_align(protocol, joints, music_beats) -> float:
    """One sequence's BeatAlign under the protocol. joints (T, 24, 3) at its fps, music one-hot."""
    start, stop = protocol.score_range
    cropped = protocols.crop(joints, (start, stop))
    music_crop = music_beats[start:start + len(cropped)]
    # music shorter than the motion: pad with "no beat" so frames stay aligned
    music_crop = np.concatenate([music_crop, np.zeros(len(cropped) - len(music_crop), dtype=bool)])
    if protocol.beat_direction == "motion":
        motion_beats = metrics.kinematic_beats(cropped, protocol.beat_order, protocol.beat_root_relative)
        return metrics.beat_align_motion(music_crop, motion_beats, protocol.beat_sigma)
    return metrics.beat_align_music(music_crop, cropped, protocol.beat_sigma, protocol.beat_smoothing_sigma)


def _split_features(matrix):
    return matrix[:, :features.KINETIC_DIM], matrix[:, features.KINETIC_DIM:]


def _style_classifier(style_model, gt_files, gt_style_features):
    if style_model and pathlib.Path(style_model).is_file():
        try:
            return metrics.StyleClassifier.load(style_model), "loaded"
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as error:  # a damaged npz is a BadZipFile
            raise UserError(f"{style_model}: not a style classifier ({error})") from None
    labels = [inputs.genre_of(path) for path in gt_files]
    try:
        classifier = metrics.train_style_classifier(gt_style_features, labels)
    except ValueError as error:
        raise UserError(f"style classifier: {error}") from None
    if style_model:
        classifier.save(style_model)
    return classifier, "trained"


def evaluate(pred, gt, protocol: protocols.Protocol, *, gt_split=None, music_dir=None,
             style=False, style_model=None, gt_beat_align=False, joints_fps=None, cache_dir=None,
             progress: bool = True, gt_joints_fps=None) -> dict:
    """Score generated dances against ground truth -> the result dict (JSON-ready).

    pred: a directory of generated motion files, scored one file per dance
    (inputs.one_file_per_dance), or a sequence of inputs.GeneratedMotion.
    gt: a directory of ground-truth motion files (also one per dance), or the AIST++ root with
    `gt_split` (one of GT_SPLIT_CHOICES). music_dir: enables BeatAlign (music per music id, see
    inputs.load_music_beats). style: also Acc_S, from a linear SVC trained on the GT (or loaded
    from / saved to `style_model`). gt_beat_align: also the GT's BeatAlign. joints_fps,
    gt_joints_fps: the rate of generated / GT (T, 24, 3) joint files that have no sidecar
    (default the protocol's, with a warning). cache_dir: GT feature cache (None: none).
    progress: progress bars (on a terminal). Every input is checked before any scoring;
    dances shorter than the protocol's crop give a warning, and so does a GT set too small
    for its covariances (check_covariance_sizes). BeatAlign comes with its shifted-beat
    baseline and the music's tempo (beat_align_with_baseline).
    The result's "inputs" says what was scored: per side its source, the number of dances and
    the files not scored (other formats of the same dances); for the generated side also the
    dances shorter than the crop.
    """
    for flag, value in (("--joints-fps", joints_fps), ("--gt-joints-fps", gt_joints_fps)):
        if value is not None and not value > 0:
            raise UserError(f"{flag} must be positive, got {value}")
    if isinstance(pred, (str, os.PathLike)):
        generated, pred_source = inputs.dances_in(pred, protocol.fps, joints_fps), str(pred)
    else:
        generated, pred_source = inputs.DanceFiles(list(pred), []), "dances given in memory"
    pred = generated.files
    if len(pred) < 2:
        raise UserError(f"{pred_source}: FID and Dist need at least 2 generated dances, found {len(pred)}")
    reference = ground_truth(gt, gt_split, protocol, gt_joints_fps)
    gt_files = reference.files
    if len(gt_files) < 2:
        raise UserError(f"{gt}: FID needs at least 2 ground-truth dances, found {len(gt_files)}")
    if style:
        for dance in pred + list(gt_files):
            inputs.music_id_of(dance)  # every file needs a genre label before any work starts
        if style_model:
            files.check_output_file(style_model)  # it is saved there unless it exists
    if gt_beat_align and not music_dir:
        raise UserError("--gt-beat-align needs --music-dir")
    beat_files = pred + (list(gt_files) if gt_beat_align else [])
    music_beats = _music_beats_for(beat_files, music_dir, protocol.fps) if music_dir else None
    warn_unknown_rates(pred, "generated", "--joints-fps", protocol.fps, joints_fps)
    warn_unknown_rates(gt_files, "ground-truth", "--gt-joints-fps", protocol.fps, gt_joints_fps)

    ranges = [protocol.score_range] + ([protocol.style_range] if style else [])
    pred_joints, pred_sets = [], [[] for _ in ranges]
    for dance in progress_bar(pred, enabled=progress, desc="generated", unit="file"):
        joints = inputs.load_joints(dance, protocol.fps, joints_fps)
        pred_joints.append(joints)
        for index, frame_range in enumerate(ranges):
            pred_sets[index].append(inputs.sequence_features(dance, joints, protocol, frame_range))
    pred_sets = [np.stack(values) for values in pred_sets]
    short = _shorter_than_crop(protocol, pred, pred_joints)
    gt_sets = inputs.cached_sequence_features(
        gt_files, protocol, ranges, cache_dir,
        progress=lambda paths: progress_bar(paths, enabled=progress, desc="ground truth", unit="file"),
        joints_fps=gt_joints_fps)

    pred_kinetic, pred_manual = _split_features(pred_sets[0])
    gt_kinetic, gt_manual = _split_features(gt_sets[0])
    covariance_warnings = {key: check_covariance_sizes(values, f"FID_{key}", label, generated)
                           for key, values, generated, label in
                           (("k", gt_kinetic, pred_kinetic, "kinetic features"),
                            ("g", gt_manual, pred_manual, "geometric features"))}
    try:
        kinetic = metrics.fid_and_dist(gt_kinetic, pred_kinetic)
        manual = metrics.fid_and_dist(gt_manual, pred_manual)
    except ValueError as error:
        raise UserError(f"metrics: {error}") from None
    result = {
        "protocol": protocol.describe(),
        "counts": {"generated": len(pred), "ground_truth": len(gt_files)},
        "inputs": inputs_record(pred_source, generated, reference),
        "FID_k": kinetic["FID"], "FID_g": manual["FID"],
        "Dist_k": kinetic["Dist"], "Dist_g": manual["Dist"],
        "GT_Dist_k": kinetic["GT_Dist"], "GT_Dist_g": manual["GT_Dist"],
        "fid_max_imaginary": {"k": kinetic["max_imaginary"], "g": manual["max_imaginary"]},
        "fid_regularised": {"k": kinetic["regularised"], "g": manual["regularised"]},
        "fid_warnings": {key: value for key, value in covariance_warnings.items() if value},
    }
    result["inputs"]["generated"]["shorter_than_crop"] = short
    if music_beats is not None:
        reports = {dance.name: beat_align_with_baseline(protocol, joints, music_beats[inputs.music_id_of(dance)])
                   for dance, joints in zip(pred, pred_joints)}
        result["BeatAlign"] = float(np.mean([report.score for report in reports.values()]))
        result["BeatAlign_shifted"] = float(np.mean([report.shifted for report in reports.values()]))
        result["beat_scores"] = {name: report.score for name, report in reports.items()}
        result["beat_scores_shifted"] = {name: report.shifted for name, report in reports.items()}
        result["beat_baseline"] = (f"the same dances against their music's beats shifted later by a random "
                                   f"{long_dance.SHIFT_RANGE[0]:g}-{long_dance.SHIFT_RANGE[1]:g} of the median beat "
                                   f"period ({long_dance.SHIFTS} draws, seed {long_dance.SHIFT_SEED})")
        result["music_tempo_bpm"] = {music_id: long_dance.tempo_bpm(np.flatnonzero(beats), protocol.fps)
                                     for music_id, beats in sorted(music_beats.items())
                                     if any(inputs.music_id_of(dance) == music_id for dance in pred)}
        result["counts"]["beat_scored"] = len(reports)
    if gt_beat_align:
        gt_scores = [beat_align(protocol, inputs.load_joints(path, protocol.fps), music_beats[inputs.music_id_of(path)])
                     for path in progress_bar(gt_files, enabled=progress, desc="GT BeatAlign", unit="file")]
        result["GT_BeatAlign"] = float(np.mean(gt_scores))
    if style:
        classifier, origin = _style_classifier(style_model, gt_files, gt_sets[1])
        labels = [inputs.genre_of(dance) for dance in pred]
        predicted = classifier.predict(pred_sets[1])
        result["Acc_S"] = float(np.mean(predicted == np.asarray(labels)))
        result["style"] = {"classifier": origin, "model": style_model,
                           "predicted": {dance.name: aist.GENRES[int(label)]
                                         for dance, label in zip(pred, predicted)}}
    return result
