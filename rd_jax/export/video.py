"""Stick-figure mp4 of a dance: front and side orthographic views, music muxed in.

Frames are drawn with matplotlib (Agg) by updating one set of bone lines in place (blitting
over a pre-rendered background) and piped as raw RGB to the ffmpeg binary that ships with
imageio-ffmpeg, so no image files are written and 600 frames take seconds.
"""
from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

import imageio_ffmpeg
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from rd_jax import skeleton
from rd_jax.data.files import atomic_path
from rd_jax.export.files import ExportError
from rd_jax.progress import progress_bar

WIDTH, HEIGHT = 640, 360  # even sizes: yuv420p needs them
_DPI = 100
_LEFT, _RIGHT, _CENTRE = "#1f77b4", "#d62728", "#333333"
# (horizontal axis, sign) of each view; y is up in both. SMPL faces +z with its left at +x,
# so seen from the front its left appears on the right of the screen (-x to the right).
VIEWS = (("front", 0, -1.0), ("side", 2, 1.0))


def _bone_colours() -> list[str]:
    left = {left for left, _ in skeleton.MIRROR_PAIRS}
    right = {right for _, right in skeleton.MIRROR_PAIRS}
    return [_LEFT if j in left else _RIGHT if j in right else _CENTRE for j in range(1, skeleton.NUM_JOINTS)]


def _projections(joints: np.ndarray) -> list[np.ndarray]:
    """(T, 24, 3) joints -> per view (T, 24, 2) screen coordinates (horizontal, up)."""
    return [np.stack([sign * joints[..., axis], joints[..., 1]], axis=-1) for _, axis, sign in VIEWS]


def _square_limits(views: list[np.ndarray], margin: float = 0.1):
    """Per view (T, 24, 2) points -> per view ((x0, x1), (y0, y1)).

    One square box per view holding every frame, so the axes never move; all views share the
    size and the vertical range, so the body has the same scale and height in each panel.
    """
    low = np.stack([points.reshape(-1, 2).min(axis=0) for points in views])
    high = np.stack([points.reshape(-1, 2).max(axis=0) for points in views])
    half = max((high - low).max() / 2.0, 0.5) * (1.0 + margin)
    centre_x = (low[:, 0] + high[:, 0]) / 2.0
    centre_y = (low[:, 1].min() + high[:, 1].max()) / 2.0
    return [((cx - half, cx + half), (centre_y - half, centre_y + half)) for cx in centre_x]


def _bone_segments(points: np.ndarray) -> np.ndarray:
    """(24, 2) joint positions of one frame -> (23, 2, 2) parent-child segments."""
    parents = np.asarray(skeleton.SMPL_PARENTS[1:])
    return np.stack([points[parents], points[1:]], axis=1)


class _StickFigureCanvas:
    """One figure whose bone lines are moved for each frame; `render(t)` gives (H, W, 3) uint8."""

    def __init__(self, joints: np.ndarray, fps: float, title: str | None):
        self.fps = fps
        self.views = _projections(joints)
        # a bare Agg canvas: no pyplot, so no global figure registry or GUI backend involved
        self.figure = Figure(figsize=(WIDTH / _DPI, HEIGHT / _DPI), dpi=_DPI)
        FigureCanvasAgg(self.figure)
        self.figure.patch.set_facecolor("white")
        self.collections = []
        floor = joints[..., 1].min()
        box = 300  # pixels per square panel
        limits = _square_limits(self.views)
        for index, ((name, _, _), points, (xlim, ylim)) in enumerate(zip(VIEWS, self.views, limits)):
            axes = self.figure.add_axes([(10 + index * (box + 20)) / WIDTH, 12 / HEIGHT, box / WIDTH, box / HEIGHT])
            axes.set_xlim(*xlim)
            axes.set_ylim(*ylim)
            axes.set_xticks([])
            axes.set_yticks([])
            axes.set_title(name, fontsize=9)
            axes.axhline(floor, color="#bbbbbb", linewidth=1)
            collection = LineCollection(_bone_segments(points[0]), colors=_bone_colours(), linewidths=3,
                                        capstyle="round", animated=True)
            axes.add_collection(collection)
            self.collections.append(collection)
        if title:
            self.figure.text(0.5, 1 - 12 / HEIGHT, title, ha="center", va="center", fontsize=10)
        self.clock = self.figure.text(1 - 10 / WIDTH, 1 - 12 / HEIGHT, "", ha="right", va="center",
                                      fontsize=9, animated=True)
        self.figure.canvas.draw()
        self.background = self.figure.canvas.copy_from_bbox(self.figure.bbox)

    def render(self, frame: int) -> np.ndarray:
        canvas = self.figure.canvas
        canvas.restore_region(self.background)
        for collection, points in zip(self.collections, self.views):
            collection.set_segments(_bone_segments(points[frame]))
            collection.axes.draw_artist(collection)
        self.clock.set_text(f"{frame / self.fps:6.2f} s")
        self.figure.draw_artist(self.clock)
        return np.asarray(canvas.buffer_rgba())[..., :3]


def _ffmpeg_command(output: Path, fps: float, duration: float, music_path: Path | None) -> list[str]:
    command = [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
               "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{WIDTH}x{HEIGHT}", "-framerate", f"{fps}",
               "-i", "pipe:0"]
    if music_path is not None:
        command += ["-i", str(music_path), "-map", "0:v:0", "-map", "1:a:0", "-c:a", "aac", "-b:a", "128k"]
    # -t trims the music to the dance; the video stream has exactly that length already.
    command += ["-c:v", "libx264", "-preset", "veryfast", "-crf", "23", "-pix_fmt", "yuv420p",
                "-t", f"{duration:.6f}", "-movflags", "+faststart", "-f", "mp4", str(output)]
    return command


def write_stick_figure_video(path, joints, fps: float, music_path=None, title: str | None = None,
                             progress: bool = True) -> Path:
    """Render (T, 24, 3) FK joints (metres, y up) at `fps` to an H.264 mp4 at `path`.

    With `music_path` the audio is encoded as AAC and cut to the dance length T / fps.
    Raises ExportError naming the file for bad joints, a missing music file or an ffmpeg failure
    (which includes music ffmpeg cannot decode); no partial mp4 is left behind.
    """
    path = Path(path)
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3) or len(joints) == 0:
        raise ExportError(f"{path}: expected joints of shape (T, 24, 3) with T > 0, got {joints.shape}")
    if not np.isfinite(joints).all():
        raise ExportError(f"{path}: joints contain NaN or infinity")
    if not fps > 0:
        raise ExportError(f"{path}: fps must be positive, got {fps}")
    music = None if music_path is None else Path(music_path)
    if music is not None and not music.is_file():
        raise ExportError(f"{music}: music file not found")

    canvas = _StickFigureCanvas(joints, fps, title)
    with atomic_path(path, keep_suffix=True) as temporary, tempfile.TemporaryFile() as log:
        command = _ffmpeg_command(temporary, fps, len(joints) / fps, music)
        encoder = subprocess.Popen(command, stdin=subprocess.PIPE, stderr=log)
        try:
            for frame in progress_bar(range(len(joints)), enabled=progress, desc=f"video {path.name}",
                                      unit="frame", leave=False):
                encoder.stdin.write(canvas.render(frame).tobytes())
        except BrokenPipeError:
            pass  # ffmpeg stopped early; its exit status and log below say why
        finally:
            try:
                encoder.stdin.close()
            except BrokenPipeError:
                pass
            status = encoder.wait()
        if status != 0:
            log.seek(0)
            message = log.read().decode(errors="replace").strip().splitlines()
            where = f" (music {music})" if music is not None else ""
            raise ExportError(f"{path}: ffmpeg failed{where}: {message[-1] if message else f'exit {status}'}")
    return path
