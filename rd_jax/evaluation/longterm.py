"""FID_k over time for long generated dances (SPEC §5; the `evaluate-longterm` command).

Every `--interval` seconds (default 3) the `--window` seconds (default 1) of motion centred
there are cut from each generated dance; FID_k of those windows against the same windows of
the ground truth (pooled over all GT anchors) gives one point of the curve. Dances longer than
their music are made by repeating the music past its end at generation time; here only the
motion is read. Writes the numbers as JSON and a PNG plot.
"""
from __future__ import annotations

import math

import numpy as np

from rd_jax.data import files
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import features, inputs, metrics, protocols, scoring
from rd_jax.progress import progress_bar


def anchor_windows(num_frames, fps, interval_s, window_s) -> list[tuple[float, int, int]]:
    """(anchor seconds, start, stop) of every window centred at k * interval (k >= 1) that fits.

    The window of w = round(window_s * fps) frames centred at frame c = round(t * fps) is
    [c - w // 2, c - w // 2 + w).
    """
    width = int(round(window_s * fps))
    windows = []
    k = 1
    while True:
        anchor = k * interval_s
        start = int(round(anchor * fps)) - width // 2
        if start + width > num_frames:
            return windows
        windows.append((anchor, start, start + width))
        k += 1


def window_kinetic_features(joints, windows, protocol) -> dict:
    """anchor -> (72,) kinetic features of joints[start:stop] (zero start per window if the protocol says)."""
    return {anchor: features.kinetic_features(protocols.crop(joints, (start, stop), protocol.zero_start),
                                              protocol.kinetic_variant)
            for anchor, start, stop in windows}


def longterm_curve(pred_files, gt_files, protocol, interval_s, window_s) -> dict:
    """FID_k per anchor. Anchors with fewer than 2 generated windows get FID_k None."""
    if not math.isfinite(window_s) or window_s * protocol.fps < 3:
        raise UserError(f"--window must be a finite number of seconds of at least 3 frames at {protocol.fps} fps, "
                        f"got {window_s:g}")
    if not math.isfinite(interval_s) or interval_s * protocol.fps < 1:
        raise UserError(f"--interval must be a finite number of seconds of at least one frame at {protocol.fps} fps "
                        f"({1 / protocol.fps:g} s), got {interval_s:g}")
    gt_windows = []
    for path in progress_bar(gt_files, desc="ground truth", unit="file"):
        joints = inputs.load_joints(path, protocol.fps)
        gt_windows.extend(window_kinetic_features(
            joints, anchor_windows(len(joints), protocol.fps, interval_s, window_s), protocol).values())
    if len(gt_windows) < 2:
        raise UserError(f"the ground truth has {plural(len(gt_windows), 'window')} of {window_s:g} s at "
                        f"{interval_s:g} s anchors; need at least 2")
    per_anchor = {}
    for path in progress_bar(pred_files, desc="generated", unit="file"):
        joints = inputs.load_joints(path, protocol.fps)
        windows = anchor_windows(len(joints), protocol.fps, interval_s, window_s)
        for anchor, value in window_kinetic_features(joints, windows, protocol).items():
            per_anchor.setdefault(anchor, []).append(value)
    if not per_anchor:
        raise UserError(f"no generated dance is long enough for the first anchor at {interval_s:g} s")
    gt_windows = np.stack(gt_windows)
    anchors = sorted(per_anchor)
    curve, counts = [], []
    for anchor in anchors:
        generated = np.stack(per_anchor[anchor])
        counts.append(len(generated))
        if len(generated) < 2:
            curve.append(None)
            continue
        normalised_gt, normalised_generated = metrics.normalise_by_ground_truth(gt_windows, generated)
        curve.append(metrics.fid(normalised_gt, normalised_generated).distance)
    return {"protocol": protocol.describe(), "interval_s": interval_s, "window_s": window_s,
            "anchors_s": anchors, "FID_k": curve, "generated_windows": counts,
            "gt_windows": len(gt_windows), "counts": {"generated": len(pred_files), "ground_truth": len(gt_files)}}


def plot_curve(result, path):
    """Write the FID_k-over-time PNG atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = [(a, v) for a, v in zip(result["anchors_s"], result["FID_k"]) if v is not None]
    figure, axis = plt.subplots(figsize=(6, 3.5))
    if points:
        axis.plot(*zip(*points), marker="o")
    axis.set_xlabel("time (s)")
    axis.set_ylabel("FID$_k$")
    axis.set_title(f"FID_k over time, {result['window_s']:g} s windows ({result['protocol']['name']})")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    try:
        with files.atomic_path(path, keep_suffix=True) as temporary:
            figure.savefig(temporary, format="png", dpi=120)
    finally:
        plt.close(figure)


def evaluate_longterm(pred_dir, gt, gt_split, protocol, interval_s: float, window_s: float) -> dict:
    """The curve of longterm_curve for a folder of generated dances (one file per dance, as
    rd_jax.evaluation.scoring.evaluate reads them) against ground truth (a folder, or the
    AIST++ root with gt_split as there), with the "inputs" record of scoring.evaluate."""
    generated = inputs.dances_in(pred_dir, protocol.fps)
    if len(generated.files) < 2:
        raise UserError(f"{pred_dir}: FID needs at least 2 generated dances, found {len(generated.files)}")
    reference = scoring.ground_truth(gt, gt_split, protocol)
    scoring.warn_unknown_rates(generated.files, "generated", None, protocol.fps)
    scoring.warn_unknown_rates(reference.files, "ground-truth", None, protocol.fps)
    result = longterm_curve(generated.files, reference.files, protocol, interval_s, window_s)
    result["inputs"] = scoring.inputs_record(str(pred_dir), generated, reference)
    return result
