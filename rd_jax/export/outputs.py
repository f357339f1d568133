"""`write_outputs`: one call that writes a generated dance in every requested format.

Formats (file names from the output stem `out/dance`):
  pkl     out/dance.pkl         AIST++-style: smpl_poses (T, 72) axis-angle, smpl_trans (T, 3),
                                smpl_scaling [1.0], fps (the dance's rate, not AIST++'s 60)
  npy     out/dance.npy         (T, 219) float32 frame vectors (SPEC §1.2, contacts dropped)
  joints  out/dance_joints.npy  (T, 24, 3) float32 FK joints, metres, y up, with their rate in
                                out/dance_joints.json (rd_jax.export.motion_files.write_joints:
                                a .npy cannot store it; returned as "joints_sidecar")
  bvh     out/dance.bvh         SMPL skeleton, centimetres (rd_jax.export.bvh)
  mp4     out/dance.mp4         stick figure, music muxed in when given (rd_jax.export.video)

Every file is written under a temporary name and moved into place when complete. Rotation
blocks are projected onto the nearest rotation first, so all formats describe the same motion.
"""
from __future__ import annotations

import concurrent.futures
from pathlib import Path

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data import aist
from rd_jax.export.bvh import write_bvh
from rd_jax.data.files import atomic_open, check_output_folder
from rd_jax.errors import plural
from rd_jax.export.files import ExportError, check_frames
from rd_jax.export.footlock import foot_lock
from rd_jax.export.motion_files import joints_sidecar, write_joints
from rd_jax.export.video import write_stick_figure_video

FORMAT_SUFFIXES = {"pkl": ".pkl", "npy": ".npy", "joints": "_joints.npy", "bvh": ".bvh", "mp4": ".mp4"}
FORMATS = tuple(FORMAT_SUFFIXES)


def output_paths(out_stem, formats=FORMATS) -> dict[str, Path]:
    """format -> file path for `out_stem`, and with "joints" also "joints_sidecar" -> the file
    its rate is stored in (every file write_outputs writes); ExportError for an unknown format."""
    unknown = sorted(set(formats) - set(FORMAT_SUFFIXES))
    if unknown:
        raise ExportError(f"{plural(len(unknown), 'unknown output format')}: {', '.join(unknown)} "
                          f"(known: {', '.join(FORMATS)})")
    stem = Path(out_stem)
    paths = {name: stem.with_name(stem.name + FORMAT_SUFFIXES[name]) for name in FORMATS if name in formats}
    if "joints" in paths:
        paths["joints_sidecar"] = joints_sidecar(paths["joints"])
    return paths


def check_output_directory(out):
    """UserError when `out` cannot become a directory of new files (tried, and nothing left
    behind: rd_jax.data.files.check_output_folder)."""
    check_output_folder(out, "--out")


def save_npy(path, array) -> Path:
    """np.save through a temporary file."""
    with atomic_open(path) as handle:
        np.save(handle, array)
    return Path(path)


def write_aist_pkl(path, frames, fps: float = motion.FPS) -> Path:
    """(T, 219|221) frames -> AIST++-style pickle (via rd_jax.data.aist.write_motion_pkl)."""
    frames = motion.rigid_frames(check_frames(frames, name=str(path)))
    if not float(fps).is_integer() or fps <= 0:
        raise ExportError(f"{path}: the pkl stores an integer fps, got {fps}")
    root, rotations, _ = motion.unpack_frames(frames)
    poses = skeleton.matrix_to_axis_angle(rotations).reshape(len(frames), 72)
    aist.write_motion_pkl(path, poses, root, smpl_scaling=1.0, fps=int(fps))
    return Path(path)


def write_outputs(frames, out_stem, formats=FORMATS, fps: float = motion.FPS, music_path=None,
                  title: str | None = None, lock_feet: bool = False, contact_threshold: float = 0.5,
                  progress: bool = True) -> dict[str, Path]:
    """Write a dance in the requested formats.

    Args:
      frames: (T, 219) or (T, 221) frame vectors at `fps` (contacts, if any, are not written).
      out_stem: path without suffix; see the module docstring for each format's file name.
      formats: any subset of FORMATS.
      music_path: audio muxed into the mp4 (cut to the dance length); ignored by other formats.
      title: caption of the mp4.
      lock_feet: apply `foot_lock` (needs (T, 221) frames with predicted contacts) first.
      contact_threshold: contact probability above which `foot_lock` treats a foot as planted.
      progress: show a progress bar while rendering the mp4.
    Returns:
      format -> path written, and "joints_sidecar" -> the joints file's rate record with "joints".
    Raises:
      ExportError naming the output for an unknown format, bad frames (shape, NaN, empty),
      bad fps or a missing music file; nothing is written in that case. The mp4 (the only
      format that can still fail, e.g. on undecodable music) is written while the others are,
      in FORMATS order, by a second thread; the others are complete when this returns or
      raises, and no partial file is left.
    """
    paths = output_paths(out_stem, formats)
    frames = check_frames(frames, name=str(out_stem))
    if not fps > 0:
        raise ExportError(f"{out_stem}: fps must be positive, got {fps}")
    if "mp4" in paths and music_path is not None and not Path(music_path).is_file():
        raise ExportError(f"{music_path}: music file not found")
    if lock_feet:
        frames = foot_lock(frames, threshold=contact_threshold)
    frames = motion.rigid_frames(frames)
    pose = frames[:, :motion.POSE_DIM]
    joints = motion.frames_to_joints(pose)
    writers = {
        "pkl": lambda path: write_aist_pkl(path, pose, fps),
        "npy": lambda path: save_npy(path, pose.astype(np.float32)),
        "joints": lambda path: write_joints(path, joints, fps),
        "bvh": lambda path: write_bvh(path, pose, fps),
        "mp4": lambda path: write_stick_figure_video(path, joints, fps, music_path=music_path, title=title,
                                                     progress=progress),
    }
    # (the joints' sidecar is written with them)
    others = [(name, path) for name, path in paths.items() if name in writers and name != "mp4"]

    def write_others():
        for name, path in others:
            writers[name](path)

    if "mp4" not in paths:
        write_others()
        return paths
    # The mp4's encoder (ffmpeg, a process of its own) is the slowest writer and this thread
    # mostly waits on it: the other formats are written meanwhile, by a second thread.
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="rd_jax_outputs") as pool:
        written = pool.submit(write_others)
        writers["mp4"](paths["mp4"])  # on a failure, leaving the `with` still waits for the others
        written.result()  # their error, if any
    return paths
