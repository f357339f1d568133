"""Motion file formats: one reader for every motion file (motion_files), conversion between
them (convert), and the outputs of generated dances: AIST++ pkl, 219-D npy, FK joints, BVH,
stick-figure mp4."""
from rd_jax.export.bvh import read_bvh, write_bvh
from rd_jax.export.files import ExportError
from rd_jax.export.footlock import foot_lock
from rd_jax.export.outputs import FORMATS, check_output_directory, output_paths, write_aist_pkl, write_outputs
from rd_jax.export.video import write_stick_figure_video

__all__ = ["FORMATS", "ExportError", "check_output_directory", "foot_lock", "output_paths", "read_bvh",
           "write_aist_pkl", "write_bvh", "write_outputs", "write_stick_figure_video"]
