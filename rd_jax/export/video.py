"""Stick-figure mp4 of a dance: front and side orthographic views, music muxed in.

Each view is a camera at a fixed scale set by the body's size (the rest skeleton's height),
so a dancer looks the same size whatever the dance does. It follows the pelvis with a dead
zone: it moves only as far as needed to keep the pelvis within the middle of the panel, so a
dance in place is shot by a still camera and one that travels 100 m stays in view. Floor
marks every FLOOR_SPACING metres move under the dancer as the camera follows, and the head
is drawn as a circle.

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
from matplotlib.patches import Circle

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


HEAD = 15
HEAD_RADIUS = 0.1  # metres, drawn around the head joint
FLOOR_SPACING = 0.5  # metres between floor marks
# Panel half-size as a multiple of the rest skeleton's height (head included), and the part of
# it around the centre the pelvis may move in before the camera follows.
VIEW_SCALE = 0.85
DEAD_ZONE = 0.2


def body_height() -> float:
    """Height of the rest skeleton from its lowest joint to the top of its head (m)."""
    rest = skeleton.rest_joint_positions()
    return float(rest[HEAD, 1] + HEAD_RADIUS - rest[:, 1].min())


def follow(positions: np.ndarray, dead_zone: float) -> np.ndarray:
    """(T,) pelvis coordinate -> (T,) camera centre that starts on it and moves only when the
    pelvis would be more than `dead_zone` from the centre, just enough to keep it there."""
    centres = np.empty_like(positions)
    centre = positions[0]
    for t, position in enumerate(positions):
        centre = np.clip(centre, position - dead_zone, position + dead_zone)
        centres[t] = centre
    return centres


def _camera_limits(views: list[np.ndarray], floor: float):
    """Per view (T, 24, 2) points -> per view (x0 (T,), y0 (T,)) lower-left panel corners and
    the panel size (m): one fixed scale for every view and frame."""
    size = 2.0 * VIEW_SCALE * body_height()
    dead_zone = DEAD_ZONE * size / 2.0
    corners = []
    for points in views:
        x = follow(points[:, 0, 0], dead_zone) - size / 2.0
        # the floor sits a fifth up the panel while the pelvis stays in the vertical dead zone
        resting = floor - 0.2 * size + size / 2.0
        y = follow(np.concatenate([[resting], points[:, 0, 1]]), dead_zone)[1:] - size / 2.0
        corners.append((x, y))
    return corners, size


def _floor_marks(x0: float, size: float, floor: float) -> np.ndarray:
    """(K, 2, 2) short vertical segments below the floor line at every FLOOR_SPACING metres in
    [x0, x0 + size]: they slide by as the camera follows."""
    first = np.ceil(x0 / FLOOR_SPACING) * FLOOR_SPACING
    marks = np.arange(first, x0 + size + 1e-9, FLOOR_SPACING)
    return np.stack([np.stack([marks, np.full_like(marks, floor)], -1),
                     np.stack([marks, np.full_like(marks, floor - 0.04 * size)], -1)], axis=1)


def _bone_segments(points: np.ndarray) -> np.ndarray:
    """(24, 2) joint positions of one frame -> (23, 2, 2) parent-child segments."""
    parents = np.asarray(skeleton.SMPL_PARENTS[1:])
    return np.stack([points[parents], points[1:]], axis=1)


class _StickFigureCanvas:
    """One figure whose bone lines, head, floor marks and camera are moved for each frame;
    `render(t)` gives (H, W, 3) uint8."""

    def __init__(self, joints: np.ndarray, fps: float, title: str | None):
        self.fps = fps
        self.views = _projections(joints)
        # the floor: the lowest joint over the first second (the seed stands on it)
        self.floor = float(joints[:max(1, int(round(fps))), :, 1].min())
        self.corners, self.size = _camera_limits(self.views, self.floor)
        # a bare Agg canvas: no pyplot, so no global figure registry or GUI backend involved
        self.figure = Figure(figsize=(WIDTH / _DPI, HEIGHT / _DPI), dpi=_DPI)
        FigureCanvasAgg(self.figure)
        self.figure.patch.set_facecolor("white")
        self.panels = []
        box = 300  # pixels per square panel
        for index, ((name, _, _), points) in enumerate(zip(VIEWS, self.views)):
            axes = self.figure.add_axes([(10 + index * (box + 20)) / WIDTH, 12 / HEIGHT, box / WIDTH, box / HEIGHT])
            axes.set_xticks([])
            axes.set_yticks([])
            axes.set_title(name, fontsize=9)
            axes.set_xlim(0.0, self.size)
            axes.set_ylim(0.0, self.size)
            # drawn in panel coordinates (metres from the lower-left corner), so the axes never
            # change and only the animated artists move
            floor_line = axes.axhline(0.0, color="#bbbbbb", linewidth=1, animated=True)
            marks = LineCollection([], colors="#bbbbbb", linewidths=1, animated=True)
            bones = LineCollection(_bone_segments(points[0]), colors=_bone_colours(), linewidths=3,
                                   capstyle="round", animated=True)
            head = Circle((0.0, 0.0), HEAD_RADIUS, facecolor="none", edgecolor=_CENTRE, linewidth=2,
                          animated=True)
            for artist in (marks, bones):
                axes.add_collection(artist)
            axes.add_patch(head)
            self.panels.append((axes, floor_line, marks, bones, head))
        if title:
            self.figure.text(0.5, 1 - 12 / HEIGHT, title, ha="center", va="center", fontsize=10)
        self.clock = self.figure.text(1 - 10 / WIDTH, 1 - 12 / HEIGHT, "", ha="right", va="center",
                                      fontsize=9, animated=True)
        self.figure.canvas.draw()
        self.background = self.figure.canvas.copy_from_bbox(self.figure.bbox)

    def render(self, frame: int) -> np.ndarray:
        canvas = self.figure.canvas
        canvas.restore_region(self.background)
        for (axes, floor_line, marks, bones, head), points, (x0, y0) in zip(self.panels, self.views, self.corners):
            corner = np.array([x0[frame], y0[frame]])
            floor = self.floor - corner[1]
            floor_line.set_ydata([floor, floor])
            marks.set_segments(_floor_marks(x0[frame], self.size, self.floor) - corner)
            bones.set_segments(_bone_segments(points[frame] - corner))
            head.center = tuple(points[frame, HEAD] - corner)
            for artist in (floor_line, marks, bones, head):
                axes.draw_artist(artist)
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
