"""Converting one motion file into another format (the `convert` command).

Formats:
  pkl     AIST++ motion pickle: smpl_poses (T, 72) axis-angle, smpl_trans (T, 3) times
          smpl_scaling, optional "fps" entry (AIST++ files have none: 60 fps)
  npy     our frame vectors (T, 219) float32 at 20 fps (a (T, 221) input keeps contacts out)
  joints  SMPL-male FK joints (T, 24, 3) float32 in metres, `*.joints.npy`, with their rate in
          the sidecar `*.joints.json` (rd_jax.export.motion_files.write_joints)
The input is read by rd_jax.export.motion_files (.npy magic bytes and shape, a .bvh by its name,
else a pickle); the output format comes from --to or else the output name. An output that is
an existing directory gets the input's name with the format's suffix in it (`convert x.pkl DIR
--to npy` writes DIR/x.npy). Joints cannot be converted back: they carry no joint rotations.
"""
from __future__ import annotations

import pathlib

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data import aist, files
from rd_jax.errors import DataError
from rd_jax.export.motion_files import read_motion, write_joints

SUFFIXES = {"joints": ".joints.npy", "npy": ".npy", "pkl": ".pkl"}  # the longest first: output_format
FORMATS = ("pkl", "npy", "joints")


def output_format(path) -> str:
    """The format an output path names (by its suffix); DataError when it names none."""
    path = pathlib.Path(path)
    if path.is_dir():
        raise DataError(f"{path}: is a directory; pass --to {'|'.join(FORMATS)} to write the converted file into it")
    name = path.name.lower()
    for target, suffix in SUFFIXES.items():
        if name.endswith(suffix):
            return target
    raise DataError(f"{path}: cannot tell the output format from the name; use --to {'|'.join(FORMATS)}")


def output_file(input_path, output_path, target: str) -> pathlib.Path:
    """Where `convert` writes: `output_path`, or `<output_path>/<input stem><suffix>` when that is an
    existing directory (as cp does). UserError when it cannot be a file or is the input itself."""
    input_path, output_path = pathlib.Path(input_path), pathlib.Path(output_path)
    if output_path.is_dir():
        output_path = output_path / (input_path.stem + SUFFIXES[target])
    files.check_output_file(output_path)
    if output_path.exists() and input_path.exists() and output_path.samefile(input_path):
        raise DataError(f"{output_path}: is the input file; give another output")
    return output_path


def _atomic_save_npy(path, array) -> None:
    with files.atomic_open(path) as handle:
        np.save(handle, array)


def rotations_to_axis_angle(rotations):
    """(T, 24, 3, 3) -> (T, 72) float32 axis-angle, after projecting each matrix to the nearest
    rotation (model outputs need not be exactly orthonormal)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    return skeleton.matrix_to_axis_angle(skeleton.orthonormalize(rotations)).reshape(
        len(rotations), 72).astype(np.float32)


def convert(input_path, output_path, target: str, fps: int = motion.FPS) -> pathlib.Path:
    """Convert one motion file -> the file written (output_file); see the module docstring."""
    if target not in FORMATS:
        raise DataError(f"unknown output format {target!r} (choose from {', '.join(FORMATS)})")
    input_path, output_path = pathlib.Path(input_path), output_file(input_path, output_path, target)
    source = read_motion(input_path)
    if source.joints is not None:
        raise DataError(f"{input_path}: joint positions cannot be converted to {target}: they "
                        "carry no joint rotations (convert from the .pkl or 219-D .npy instead)")
    if source.source == "npy":
        if fps != motion.FPS:
            raise DataError(f"{input_path}: 219-D frames are {motion.FPS} fps and cannot be "
                            f"resampled to {fps} fps")
    else:
        if fps <= 0 or source.fps % fps:
            raise DataError(f"{input_path}: --fps {fps} does not divide the source rate {source.fps}")
        if target == "npy" and fps != motion.FPS:
            raise DataError(f"{output_path}: our .npy frames are {motion.FPS} fps; --fps {fps} applies "
                            "to pkl and joints outputs only")
    root, rotations, _ = motion.unpack_frames(motion.resample(source.pose, source.fps, fps))
    if target == "pkl":
        aist.write_motion_pkl(output_path, rotations_to_axis_angle(rotations), root,
                              smpl_scaling=1.0, fps=fps)
    elif target == "npy":
        _atomic_save_npy(output_path, motion.pack_frames(root, rotations).astype(np.float32))
    else:
        write_joints(output_path, skeleton.forward_kinematics(rotations, root), fps)
    return output_path
