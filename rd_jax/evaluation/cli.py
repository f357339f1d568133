"""`python -m rd_jax evaluate`: FID_k, FID_g, Dist_k, Dist_g, BeatAlign, Acc_S under a protocol.

    python -m rd_jax evaluate --pred DIR --gt DIR --protocol robustdancer \
        [--music-dir DIR] [--style] --json OUT.json

The protocol (printed and stored in the JSON) fixes fps, crop, zero start and beat detector;
--seed-frames / --frames override the crop and rename the protocol accordingly.
"""
from __future__ import annotations

import pathlib

import numpy as np
from tqdm import tqdm

from rd_jax.errors import UserError
from rd_jax.data import aist
from rd_jax.data.files import atomic_write_json
from rd_jax.evaluation import features, inputs, metrics, protocols

GT_SPLIT_CHOICES = ("protocol", "train", "val", "test", "all")


def add_arguments(parser):
    parser.add_argument("--pred", required=True, help="directory of generated motions (.npy joints / 219-D, .pkl)")
    parser.add_argument("--gt", required=True,
                        help="directory of ground-truth motions, or the AIST++ root with --gt-split")
    parser.add_argument("--gt-split", choices=GT_SPLIT_CHOICES,
                        help="read GT from <gt>/motions using the AIST++ split files minus the ignore list "
                             "('protocol': the protocol's GT set)")
    parser.add_argument("--protocol", required=True, choices=sorted(protocols.PROTOCOLS))
    parser.add_argument("--music-dir", help="music per music id: <id>.npy beat one-hots at the protocol's fps, "
                                            "or audio (<id>.wav ...) to beat-track; enables BeatAlign")
    parser.add_argument("--gt-beat-align", action="store_true",
                        help="also report the ground truth's BeatAlign (needs --music-dir with every GT music)")
    parser.add_argument("--style", action="store_true", help="also report Acc_S (linear SVC on GT genres)")
    parser.add_argument("--style-model", help="style classifier .npz: loaded if it exists, else trained on GT and saved")
    parser.add_argument("--joints-fps", type=int,
                        help="frame rate of generated (T, 24, 3) .npy joint files (default: the protocol's)")
    parser.add_argument("--seed-frames", type=int, help="override the protocol's skipped seed frames")
    parser.add_argument("--frames", help="override the protocol's scored frames: a number or 'all'")
    parser.add_argument("--cache-dir", default=None, help=f"GT feature cache (default {inputs.default_cache_dir()})")
    parser.add_argument("--no-cache", action="store_true", help="do not read or write the GT feature cache")
    parser.add_argument("--json", required=True, help="output JSON file")


def _frames_override(value):
    if value is None:
        return "keep"
    if value == "all":
        return None
    try:
        frames = int(value)
    except ValueError:
        raise UserError(f"--frames must be a number or 'all', got {value!r}") from None
    if frames < 3:
        raise UserError(f"--frames must be at least 3, got {frames}")
    return frames


def resolve_protocol(args) -> protocols.Protocol:
    if args.seed_frames is not None and args.seed_frames < 0:
        raise UserError(f"--seed-frames must be >= 0, got {args.seed_frames}")
    return protocols.get_protocol(args.protocol).with_crop(args.seed_frames, _frames_override(args.frames))


def ground_truth_files(gt, gt_split, protocol) -> list[pathlib.Path]:
    """GT motion files: every file of a directory, or an AIST++ split minus the ignore list."""
    if gt_split is None:
        return inputs.list_motion_files(gt)
    if gt_split == "protocol":
        if protocol.gt_splits is None:
            raise UserError(f"protocol {protocol.name} has no AIST++ split for its GT ({protocol.gt_set}); "
                            "pass --gt DIR of files or a named --gt-split")
        splits = protocol.gt_splits
    else:
        splits = aist.SPLITS if gt_split == "all" else (gt_split,)
    ignored = aist.read_ignore_list(gt)
    names = [name for split in splits for name in aist.read_split(gt, split) if name not in ignored]
    files = [pathlib.Path(gt) / "motions" / f"{name}.pkl" for name in names]
    missing = [str(path) for path in files if not path.is_file()]
    if missing:
        raise UserError(f"{len(missing)} GT motions of the split are missing, e.g. {missing[0]}")
    return files


def _music_beats_for(files, music_dir, fps) -> dict:
    """music id -> beat one-hot for every file's music; fails before any scoring if one is missing."""
    beats = {}
    for path in files:
        music_id = inputs.music_id_of(path)
        if music_id not in beats:
            try:
                beats[music_id] = inputs.load_music_beats(music_dir, music_id, fps)
            except UserError as error:
                raise UserError(f"no usable music for {path.name} (music id {music_id}): {error}") from None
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


def _style_classifier(args, gt_files, gt_style_features):
    if args.style_model and pathlib.Path(args.style_model).is_file():
        try:
            return metrics.StyleClassifier.load(args.style_model), "loaded"
        except (OSError, ValueError, KeyError) as error:
            raise UserError(f"{args.style_model}: not a style classifier ({error})") from None
    labels = [inputs.genre_of(path) for path in gt_files]
    try:
        classifier = metrics.train_style_classifier(gt_style_features, labels)
    except ValueError as error:
        raise UserError(f"style classifier: {error}") from None
    if args.style_model:
        classifier.save(args.style_model)
    return classifier, "trained"


def evaluate(args) -> dict:
    protocol = resolve_protocol(args)
    if args.joints_fps is not None and args.joints_fps <= 0:
        raise UserError(f"--joints-fps must be positive, got {args.joints_fps}")
    print(protocol.summary_line())
    pred_files = inputs.list_motion_files(args.pred)
    if len(pred_files) < 2:
        raise UserError(f"{args.pred}: FID and Dist need at least 2 generated files, found {len(pred_files)}")
    gt_files = ground_truth_files(args.gt, args.gt_split, protocol)
    if len(gt_files) < 2:
        raise UserError(f"{args.gt}: FID needs at least 2 ground-truth files, found {len(gt_files)}")
    if args.style:
        for path in list(pred_files) + list(gt_files):
            inputs.music_id_of(path)  # every file needs a genre label before any work starts
    if args.gt_beat_align and not args.music_dir:
        raise UserError("--gt-beat-align needs --music-dir")
    beat_files = list(pred_files) + (list(gt_files) if args.gt_beat_align else [])
    music_beats = _music_beats_for(beat_files, args.music_dir, protocol.fps) if args.music_dir else None

    ranges = [protocol.score_range] + ([protocol.style_range] if args.style else [])
    pred_joints, pred_sets = [], [[] for _ in ranges]
    for path in tqdm(pred_files, desc="generated", unit="file"):
        joints = inputs.load_joints(path, protocol.fps, args.joints_fps)
        pred_joints.append(joints)
        for index, frame_range in enumerate(ranges):
            pred_sets[index].append(inputs.sequence_features(path, joints, protocol, frame_range))
    pred_sets = [np.stack(values) for values in pred_sets]
    cache_dir = None if args.no_cache else (args.cache_dir or inputs.default_cache_dir())
    gt_sets = inputs.cached_sequence_features(
        gt_files, protocol, ranges, cache_dir,
        progress=lambda paths: tqdm(paths, desc="ground truth", unit="file"))

    pred_kinetic, pred_manual = _split_features(pred_sets[0])
    gt_kinetic, gt_manual = _split_features(gt_sets[0])
    try:
        kinetic = metrics.fid_and_dist(gt_kinetic, pred_kinetic)
        manual = metrics.fid_and_dist(gt_manual, pred_manual)
    except ValueError as error:
        raise UserError(f"metrics: {error}") from None
    result = {
        "protocol": protocol.describe(),
        "counts": {"generated": len(pred_files), "ground_truth": len(gt_files)},
        "FID_k": kinetic["FID"], "FID_g": manual["FID"],
        "Dist_k": kinetic["Dist"], "Dist_g": manual["Dist"],
        "GT_Dist_k": kinetic["GT_Dist"], "GT_Dist_g": manual["GT_Dist"],
        "fid_max_imaginary": {"k": kinetic["max_imaginary"], "g": manual["max_imaginary"]},
        "fid_regularised": {"k": kinetic["regularised"], "g": manual["regularised"]},
    }
    if music_beats is not None:
        scores = {path.name: beat_align(protocol, joints, music_beats[inputs.music_id_of(path)])
                  for path, joints in zip(pred_files, pred_joints)}
        result["BeatAlign"] = float(np.mean(list(scores.values())))
        result["beat_scores"] = scores
        result["counts"]["beat_scored"] = len(scores)
    if args.gt_beat_align:
        gt_scores = [beat_align(protocol, inputs.load_joints(path, protocol.fps), music_beats[inputs.music_id_of(path)])
                     for path in tqdm(gt_files, desc="GT BeatAlign", unit="file")]
        result["GT_BeatAlign"] = float(np.mean(gt_scores))
    if args.style:
        classifier, origin = _style_classifier(args, gt_files, gt_sets[1])
        labels = [inputs.genre_of(path) for path in pred_files]
        predicted = classifier.predict(pred_sets[1])
        result["Acc_S"] = float(np.mean(predicted == np.asarray(labels)))
        result["style"] = {"classifier": origin, "model": args.style_model,
                           "predicted": {path.name: aist.GENRES[int(label)]
                                         for path, label in zip(pred_files, predicted)}}
    return result


def run(args):
    result = evaluate(args)
    atomic_write_json(args.json, result)
    shown = [key for key in ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S",
                                        "GT_Dist_k", "GT_Dist_g", "GT_BeatAlign") if key in result]
    print("  ".join(f"{key} {result[key]:.4f}" for key in shown))
    imaginary = result["fid_max_imaginary"]
    print(f"FID sqrtm: largest dropped imaginary part {imaginary['k']:.2g} (k), {imaginary['g']:.2g} (g)"
          + ("; covariances regularised" if any(result["fid_regularised"].values()) else ""))
    print(f"wrote {args.json}")
    return 0
