"""`python -m rd_jax evaluate`: FID_k, FID_g, Dist_k, Dist_g, BeatAlign, Acc_S under a protocol
(rd_jax.api.evaluate).

    python -m rd_jax evaluate --pred DIR --gt DIR --protocol robustdancer \
        [--music-dir DIR] [--style] --json OUT.json

The protocol (printed and stored in the JSON) fixes fps, crop, zero start and beat detector;
--seed-frames / --frames override the crop and rename the protocol accordingly. Then come the
dances scored (one per dance of --pred, see rd_jax.api.evaluate) and the GT set actually used
(the result's "inputs"), and the metrics.
"""
from __future__ import annotations

from rd_jax import api
from rd_jax.data.files import atomic_write_json, check_output_file
from rd_jax.errors import UserError, plural
from rd_jax.evaluation import inputs, protocols
from rd_jax.evaluation.scoring import GT_SPLIT_CHOICES
from rd_jax.export.outputs import FORMAT_SUFFIXES


def add_arguments(parser):
    parser.add_argument("--pred", required=True,
                        help="directory of generated motions (.npy joints / 219-D, .pkl, .bvh), one dance per "
                             "file name: of NAME.npy, NAME.pkl, NAME.bvh and NAME_joints.npy the first is scored")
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
                        help="frame rate of generated (T, 24, 3) .npy joint files that store none (no NAME.json "
                             "sidecar beside them, as generate and convert write; default: the protocol's, "
                             "with a warning)")
    parser.add_argument("--gt-joints-fps", type=int,
                        help="the same for ground-truth joint files (default: the protocol's, with a warning)")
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


def input_lines(record: dict) -> list[str]:
    """What a result scored (its "inputs"), one line per side."""
    preference = ", ".join(f"NAME{FORMAT_SUFFIXES[name]}" for name in inputs.DANCE_FORMAT_PREFERENCE)
    lines = []
    for side, label in (("generated", "generated"), ("ground_truth", "ground truth")):
        entry = record[side]
        unscored = entry["unscored_files"]
        lines.append(f"{label}: {plural(entry['dances'], 'dance')} from {entry['source']}"
                     + (f"; not scored: {plural(len(unscored), 'more file')} with other formats of them "
                        f"(one file per dance, the first of {preference})" if unscored else ""))
    return lines


def beat_baseline_line(result: dict) -> str:
    """BeatAlign beside its chance level and the tempo of the music beats (a result's keys)."""
    tempos = [value for value in result["music_tempo_bpm"].values() if value is not None]
    tempo = ("no tempo (under 2 music beats)" if not tempos else f"{tempos[0]:.1f} BPM" if len(tempos) == 1
             else f"{min(tempos):.1f}-{max(tempos):.1f} BPM over {plural(len(tempos), 'song')}")
    return (f"BeatAlign {result['BeatAlign']:.4f} vs {result['BeatAlign_shifted']:.4f} with the beats shifted "
            f"(chance level: {result['beat_baseline']}); music beats' tempo {tempo}")


def run(args):
    check_output_file(args.json)
    protocol = resolve_protocol(args)
    print(protocol.summary_line())
    result = api.evaluate(args.pred, args.gt, protocol, gt_split=args.gt_split, music_dir=args.music_dir,
                          style=args.style, style_model=args.style_model, gt_beat_align=args.gt_beat_align,
                          joints_fps=args.joints_fps, cache=not args.no_cache, cache_dir=args.cache_dir,
                          gt_joints_fps=args.gt_joints_fps)
    atomic_write_json(args.json, result)
    print("\n".join(input_lines(result["inputs"])))
    shown = [key for key in ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S",
                                        "GT_Dist_k", "GT_Dist_g", "GT_BeatAlign") if key in result]
    print("  ".join(f"{key} {result[key]:.4f}" for key in shown))
    if "BeatAlign" in result:
        print(beat_baseline_line(result))
    imaginary = result["fid_max_imaginary"]
    print(f"FID sqrtm: largest dropped imaginary part {imaginary['k']:.2g} (k), {imaginary['g']:.2g} (g)"
          + ("; covariances regularised" if any(result["fid_regularised"].values()) else ""))
    print(f"wrote {args.json}")
    return 0
