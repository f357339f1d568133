"""`python -m rd_jax evaluate-longterm`: FID_k over time for long generated dances (SPEC §5).

Every `--interval` seconds (default 3) the `--window` seconds (default 1) of motion centred
there are cut from each generated dance; FID_k of those windows against the same windows of
the ground truth (pooled over all GT anchors) gives one point of the curve. Dances longer than
their music are made by repeating the music past its end at generation time; here only the
motion is read. Writes the numbers as JSON and a PNG plot.
"""
from __future__ import annotations


import numpy as np
from tqdm import tqdm

from rd_jax.errors import UserError
from rd_jax.data import files
from rd_jax.evaluation import cli as evaluate_cli
from rd_jax.evaluation import features, inputs, metrics, protocols


def add_arguments(parser):
    parser.add_argument("--pred", required=True, help="directory of long generated motions")
    parser.add_argument("--gt", required=True, help="directory of GT motions, or the AIST++ root with --gt-split")
    parser.add_argument("--gt-split", choices=evaluate_cli.GT_SPLIT_CHOICES,
                        help="read GT from <gt>/motions by AIST++ split minus the ignore list")
    parser.add_argument("--protocol", default="robustdancer", choices=sorted(protocols.PROTOCOLS),
                        help="fps, zero start and kinetic variant of the features (default robustdancer)")
    parser.add_argument("--interval", type=float, default=3.0, help="seconds between anchors (default 3)")
    parser.add_argument("--window", type=float, default=1.0, help="seconds of motion per anchor (default 1)")
    parser.add_argument("--json", required=True, help="output JSON file")
    parser.add_argument("--plot", required=True, help="output PNG file")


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
    if window_s * protocol.fps < 3:
        raise UserError(f"--window {window_s:g} s is under 3 frames at {protocol.fps} fps")
    if interval_s <= 0:
        raise UserError(f"--interval must be positive, got {interval_s:g}")
    gt_windows = []
    for path in tqdm(gt_files, desc="ground truth", unit="file"):
        joints = inputs.load_joints(path, protocol.fps)
        gt_windows.extend(window_kinetic_features(
            joints, anchor_windows(len(joints), protocol.fps, interval_s, window_s), protocol).values())
    if len(gt_windows) < 2:
        raise UserError(f"the ground truth has {len(gt_windows)} windows of {window_s:g} s at "
                        f"{interval_s:g} s anchors; need at least 2")
    per_anchor = {}
    for path in tqdm(pred_files, desc="generated", unit="file"):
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


def run(args):
    protocol = protocols.get_protocol(args.protocol)
    print(protocol.summary_line())
    pred_files = inputs.list_motion_files(args.pred)
    if len(pred_files) < 2:
        raise UserError(f"{args.pred}: FID needs at least 2 generated files, found {len(pred_files)}")
    gt_files = evaluate_cli.ground_truth_files(args.gt, args.gt_split, protocol)
    result = longterm_curve(pred_files, gt_files, protocol, args.interval, args.window)
    plot_curve(result, args.plot)
    files.atomic_write_json(args.json, result)
    for anchor, value, count in zip(result["anchors_s"], result["FID_k"], result["generated_windows"]):
        print(f"  {anchor:7.1f} s  FID_k {'n/a' if value is None else f'{value:.3f}'}  ({count} windows)")
    print(f"wrote {args.json} and {args.plot}")
    return 0
