"""`python -m rd_jax preprocess --aist DIR --music DIR --out DIR` (rd_jax.data.preprocess)."""
from __future__ import annotations

import os
import pathlib

from rd_jax.data import cache, labels, music
from rd_jax.data.preprocess import preprocess
from rd_jax.errors import plural


def add_arguments(parser):
    parser.add_argument("--aist", required=True, type=pathlib.Path,
                        help="AIST++ root holding motions/, splits/ and ignore_list.txt")
    parser.add_argument("--music", required=True, type=pathlib.Path,
                        help="folder of <music_id>.wav (or .flac/.ogg/.mp3)")
    parser.add_argument("--out", required=True, type=pathlib.Path, help="cache directory to write")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="worker processes (default: all cores)")
    parser.add_argument("--beat-source", choices=music.BEAT_SOURCES, default="onset",
                        help="music events behind the music frames-to-next-beat (default: onset)")
    parser.add_argument("--contact-threshold", type=float, default=labels.CONTACT_THRESHOLD_M_S,
                        help="ankle speed in m/s below which a foot is in contact (default 0.6)")


def run(args):
    summary = preprocess(args.aist, args.music, args.out, workers=args.workers,
                         beat_source=args.beat_source, contact_threshold_m_s=args.contact_threshold)
    print(f"{plural(summary['sequences'], 'sequence')} ({summary['computed_sequences']} computed, "
          f"{summary['too_short']} too short), {plural(summary['music'], 'music piece')} "
          f"({summary['computed_music']} computed), {summary['ignored']} ignored -> "
          f"{pathlib.Path(args.out) / cache.INDEX_NAME}")
    return 0
