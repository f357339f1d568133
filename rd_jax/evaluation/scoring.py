"""Scoring generated dances against ground truth under a protocol: FID_k, FID_g, Dist_k,
Dist_g, BeatAlign, Acc_S (rd_jax.api.evaluate and the `evaluate` command).

The protocol fixes fps, crop, zero start and beat detector; it is stored with every result.
"""
from __future__ import annotations

import os
import pathlib
import warnings
from typing import NamedTuple

import numpy as np

from rd_jax.data import aist, files
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import features, inputs, metrics, protocols
from rd_jax.progress import progress_bar

GT_SPLIT_CHOICES = ("protocol", "train", "val", "test", "all")


class GroundTruth(NamedTuple):
    """The ground-truth dances scored against: one file per dance."""
    files: list        # [pathlib.Path]
    unscored: list     # [pathlib.Path] other formats of the same dances (a folder only)
    description: str   # which set, e.g. "the train split of data/aistpp less the 28 dances of its ignore list; ..."


def ground_truth(gt, gt_split, protocol) -> GroundTruth:
    """GT motion files: every dance of a directory (inputs.dances_in), or an AIST++ split
    minus the ignore list, each name once."""
    if gt_split is None:
        dances = inputs.dances_in(gt, protocol.fps)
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
        except (OSError, ValueError, KeyError) as error:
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
             progress: bool = True) -> dict:
    """Score generated dances against ground truth -> the result dict (JSON-ready).

    pred: a directory of generated motion files, scored one file per dance
    (inputs.one_file_per_dance), or a sequence of inputs.GeneratedMotion.
    gt: a directory of ground-truth motion files (also one per dance), or the AIST++ root with
    `gt_split` (one of GT_SPLIT_CHOICES). music_dir: enables BeatAlign (music per music id, see
    inputs.load_music_beats). style: also Acc_S, from a linear SVC trained on the GT (or loaded
    from / saved to `style_model`). gt_beat_align: also the GT's BeatAlign. joints_fps: the
    rate of (T, 24, 3) joint files (default the protocol's). cache_dir: GT feature cache (None:
    none). progress: progress bars (on a terminal). Every input is checked before any scoring;
    dances shorter than the protocol's crop give a warning.
    The result's "inputs" says what was scored: per side its source, the number of dances and
    the files not scored (other formats of the same dances); for the generated side also the
    dances shorter than the crop.
    """
    if joints_fps is not None and joints_fps <= 0:
        raise UserError(f"--joints-fps must be positive, got {joints_fps}")
    if isinstance(pred, (str, os.PathLike)):
        generated, pred_source = inputs.dances_in(pred, protocol.fps, joints_fps), str(pred)
    else:
        generated, pred_source = inputs.DanceFiles(list(pred), []), "dances given in memory"
    pred = generated.files
    if len(pred) < 2:
        raise UserError(f"{pred_source}: FID and Dist need at least 2 generated dances, found {len(pred)}")
    reference = ground_truth(gt, gt_split, protocol)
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
        progress=lambda paths: progress_bar(paths, enabled=progress, desc="ground truth", unit="file"))

    pred_kinetic, pred_manual = _split_features(pred_sets[0])
    gt_kinetic, gt_manual = _split_features(gt_sets[0])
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
    }
    result["inputs"]["generated"]["shorter_than_crop"] = short
    if music_beats is not None:
        scores = {dance.name: beat_align(protocol, joints, music_beats[inputs.music_id_of(dance)])
                  for dance, joints in zip(pred, pred_joints)}
        result["BeatAlign"] = float(np.mean(list(scores.values())))
        result["beat_scores"] = scores
        result["counts"]["beat_scored"] = len(scores)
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
