"""Stick-figure mp4 of a dance: front and side orthographic views, music muxed in.

Each view is a camera at a fixed scale set by the body's size (the rest skeleton's height),
so a dancer looks the same size whatever the dance does. It follows the pelvis with a dead
zone: it moves only as far as needed to keep the pelvis within the middle of the panel, so a
dance in place is shot by a still camera and one that travels 100 m stays in view. Floor
marks every FLOOR_SPACING metres move under the dancer as the camera follows, and the head
is drawn as a circle.

How it is fast (about 1,000 frames/s for the drawing on one core, 961 for a 288-s dance on a
2-core AMD EPYC; the H.264 encoder takes more CPU, 9 s for those 5,760 frames):
matplotlib draws only the still parts once (white page, panel frames, titles); the clock's
digits are drawn once per digit and slot with matplotlib's own font rasteriser. The moving
parts are drawn with numpy straight into the encoder's picture format (YUV 4:2:0, BT.601
limited range, the conversion ffmpeg would otherwise do per frame): every stroke (a bone, the
floor line, a floor mark, the head's circle) is an anti-aliased round-capped line whose
coverage is its distance field, computed in a small window around it for a chunk of frames
at once, and composited over what is drawn before it in the order matplotlib used. Chunks
are piped by a writer thread as raw yuv420p to the ffmpeg binary that ships with
imageio-ffmpeg while the next chunk is drawn, so no image files are written.

Everything drawn depends only on the frames so far (the camera follows causally, the floor is
the first second's), so a video can be written while its dance is still being generated
(VideoStream: the demo draws during the rollout); the music is encoded as AAC by a second
ffmpeg meanwhile and the two streams are muxed, without encoding again, at the end.
"""
from __future__ import annotations

import contextlib
import queue
import re
import subprocess
import tempfile
import threading
from pathlib import Path

import imageio_ffmpeg
import numpy as np

from rd_jax import skeleton
from rd_jax.data.files import atomic_path
from rd_jax.export.files import ExportError
from rd_jax.progress import progress_bar

WIDTH, HEIGHT = 640, 360  # even sizes: yuv420p needs them
_DPI = 100
_LEFT, _RIGHT, _CENTRE, _FLOOR = "#1f77b4", "#d62728", "#333333", "#bbbbbb"
# (horizontal axis, sign) of each view; y is up in both. SMPL faces +z with its left at +x,
# so seen from the front its left appears on the right of the screen (-x to the right).
VIEWS = (("front", 0, -1.0), ("side", 2, 1.0))
# Square panels of PANEL pixels, their left columns and the row just below them (image rows
# count down from the top); every coordinate here is even, so a 2x2 chroma block never
# straddles a panel's edge.
PANEL = 300
PANEL_LEFTS = (10, 330)
PANEL_TOP = HEIGHT - 12 - PANEL
# Line widths in pixels (matplotlib's points at _DPI).
_POINT = _DPI / 72.0
BONE_WIDTH, HEAD_WIDTH, FLOOR_WIDTH = 3 * _POINT, 2 * _POINT, 1 * _POINT
CHUNK = 48  # frames drawn (and piped) together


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


def follow(positions: np.ndarray, dead_zone: float, start: float | None = None) -> np.ndarray:
    """(T,) pelvis coordinate -> (T,) camera centre that starts at `start` (None: on the first
    position) and moves only when the pelvis would be more than `dead_zone` from the centre,
    just enough to keep it there. Causal: a dance followed chunk by chunk, each chunk starting
    where the last one ended, is followed as it would be whole."""
    values = np.asarray(positions, dtype=np.float64).tolist()  # Python floats: 20x numpy scalars
    centres = []
    centre = start if start is not None else values[0] if values else 0.0
    for position in values:
        centre = min(max(centre, position - dead_zone), position + dead_zone)
        centres.append(centre)
    return np.asarray(centres, dtype=np.float64).reshape(np.shape(positions))


class _Camera:
    """Per view, the lower-left corner of its panel (metres), following the pelvis chunk by
    chunk; one panel size for every view and frame."""

    def __init__(self, floor: float):
        self.size = 2.0 * VIEW_SCALE * body_height()
        self.dead_zone = DEAD_ZONE * self.size / 2.0
        # the floor sits a fifth up the panel while the pelvis stays in the vertical dead zone
        resting = floor - 0.2 * self.size + self.size / 2.0
        self.centres = [[None, resting] for _ in VIEWS]  # per view (horizontal, vertical); None: on the pelvis

    def corners(self, views: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per view (F, 24, 2) points of the next F frames -> per view (x0 (F,), y0 (F,))."""
        corners = []
        for points, centre in zip(views, self.centres):
            x, y = (follow(points[:, 0, axis], self.dead_zone, centre[axis]) for axis in (0, 1))
            centre[:] = x[-1], y[-1]
            corners.append((x - self.size / 2.0, y - self.size / 2.0))
        return corners


def rgb_to_yuv(rgb) -> np.ndarray:
    """(..., 3) RGB in 0..255 -> (..., 3) float Y, Cb, Cr (BT.601, limited range: what ffmpeg
    converts rgb24 to yuv420p with, and what decoders assume for an untagged stream)."""
    rgb = np.asarray(rgb, dtype=np.float64) / 255.0
    matrix = np.array([[65.481, 128.553, 24.966], [-37.797, -74.203, 112.0], [112.0, -93.786, -18.214]])
    return rgb @ matrix.T + np.array([16.0, 128.0, 128.0])


def _hex_yuv(colour: str) -> np.ndarray:
    return rgb_to_yuv([int(colour[i:i + 2], 16) for i in (1, 3, 5)])


class _Frames:
    """The planes of one frame (Y, then Cb and Cr at half size), several frames in one flat
    uint8 buffer: `buffer[f]` is frame f exactly as ffmpeg's rawvideo yuv420p reads it."""

    LUMA = WIDTH * HEIGHT
    CHROMA = LUMA // 4
    SIZE = LUMA + 2 * CHROMA

    def __init__(self, background: np.ndarray, count: int):
        self.buffer = np.empty((count, self.SIZE), np.uint8)
        self.buffer[:] = background
        self.flat = self.buffer.reshape(-1)
        self.starts = np.arange(count, dtype=np.int64) * self.SIZE
        self.count = count

    def luma(self) -> np.ndarray:
        """(F, H, W) view of the Y planes."""
        return self.buffer[:, :self.LUMA].reshape(self.count, HEIGHT, WIDTH)


_PATTERNS: dict = {}


def _window_offsets(rows: int, columns: int, stride: int) -> np.ndarray:
    """(rows, columns) offsets of a window's pixels in a plane `stride` pixels wide."""
    key = (rows, columns, stride)
    if key not in _PATTERNS:
        _PATTERNS[key] = np.arange(rows, dtype=np.int64)[:, None] * stride + np.arange(columns, dtype=np.int64)
    return _PATTERNS[key]


def _composite(frames: _Frames, coverage: np.ndarray, top: np.ndarray, left: np.ndarray, yuv: np.ndarray,
               chroma: bool = True) -> None:
    """Blend colour `yuv` with per-pixel `coverage` (F, h, w) (h, w even) over the windows whose
    upper-left pixels are (top, left) (F,) (even) in each frame's planes."""
    count, rows, columns = coverage.shape
    flat = frames.flat
    index = (frames.starts[:count] + top * WIDTH + left)[:, None, None] + _window_offsets(rows, columns, WIDTH)
    old = flat.take(index).astype(np.float32)
    old += (np.float32(yuv[0]) - old) * coverage
    old += 0.5
    flat[index] = old.astype(np.uint8)  # truncating the + 0.5: rounded to nearest
    if not chroma:
        return
    # a 2x2 block's chroma: the mean of its four blends, i.e. the blend by the mean coverage
    # (exact over a block of one colour, as the background and every stroke's interior are)
    block = coverage[:, 0::2, 0::2] + coverage[:, 1::2, 0::2]
    block += coverage[:, 0::2, 1::2]
    block += coverage[:, 1::2, 1::2]
    block *= 0.25
    index = ((frames.starts[:count] + frames.LUMA + (top // 2) * (WIDTH // 2) + left // 2)[:, None, None]
             + _window_offsets(rows // 2, columns // 2, WIDTH // 2))
    for plane in (1, 2):
        old = flat.take(index).astype(np.float32)
        old += (np.float32(yuv[plane]) - old) * block
        old += 0.5
        flat[index] = old.astype(np.uint8)
        index += frames.CHROMA


def _window(low: np.ndarray, high: np.ndarray, panel_left: int):
    """Per frame (F, 2) lower and upper (x, y) pixel bounds of a stroke -> a window of one
    even size (h, w) for every frame and its even upper-left corners (top, left) (F,), inside
    the panel: it holds every pixel of the stroke that lies in the panel (a stroke is clipped
    to its panel, as matplotlib clips to the axes)."""
    origin = np.floor(np.clip(low, -1e9, 1e9) / 2.0) * 2.0
    extent = np.minimum(np.max(np.clip(high, -1e9, 1e9) - origin, axis=0), PANEL)
    columns, rows = (int(value) for value in np.ceil(extent / 2.0) * 2.0)
    left = np.clip(origin[:, 0], panel_left, panel_left + PANEL - columns).astype(np.int64)
    top = np.clip(origin[:, 1], PANEL_TOP, PANEL_TOP + PANEL - rows).astype(np.int64)
    return (rows, columns), top, left


def draw_segments(frames: _Frames, start: np.ndarray, end: np.ndarray, width: float, yuv: np.ndarray,
                  panel_left: int, chroma: bool = True) -> None:
    """One anti-aliased round-capped line per frame from `start` to `end` (F, 2) (x = column,
    y = row, pixel units: pixel (r, c) covers [c, c + 1) x [r, r + 1)), `width` pixels wide."""
    half = 0.5 * width
    (rows, columns), top, left = _window(np.minimum(start, end) - half - 1.0, np.maximum(start, end) + half + 1.0,
                                         panel_left)
    if rows == 0 or columns == 0:
        return
    # pixel centres relative to the start, (F, w) and (F, h)
    x = (left[:, None] + np.arange(columns) + 0.5 - start[:, :1]).astype(np.float32)
    y = (top[:, None] + np.arange(rows) + 0.5 - start[:, 1:]).astype(np.float32)
    direction = end - start
    length2 = np.sum(direction * direction, axis=1)
    inverse = np.divide(1.0, length2, out=np.zeros_like(length2), where=length2 > 0)
    dx, dy = (direction[:, i].astype(np.float32)[:, None, None] for i in (0, 1))
    # the nearest point of the segment: start + t * direction, t in [0, 1]
    t = (x * (direction[:, :1] * inverse[:, None]).astype(np.float32))[:, None, :] \
        + (y * (direction[:, 1:] * inverse[:, None]).astype(np.float32))[:, :, None]
    np.clip(t, 0.0, 1.0, out=t)
    across = x[:, None, :] - t * dx
    along = y[:, :, None] - t * dy
    across *= across
    along *= along
    across += along
    np.sqrt(across, out=across)
    # coverage: 1 within the half width, falling to 0 over one pixel
    coverage = np.subtract(np.float32(half + 0.5), across, out=across)
    np.clip(coverage, 0.0, 1.0, out=coverage)
    _composite(frames, coverage, top, left, yuv, chroma)


def draw_rings(frames: _Frames, centre: np.ndarray, radius: float, width: float, yuv: np.ndarray,
               panel_left: int) -> None:
    """One anti-aliased circle per frame around `centre` (F, 2) (pixels, as draw_segments)."""
    half = 0.5 * width
    reach = radius + half + 1.0
    (rows, columns), top, left = _window(centre - reach, centre + reach, panel_left)
    if rows == 0 or columns == 0:
        return
    x = (left[:, None] + np.arange(columns) + 0.5 - centre[:, :1]).astype(np.float32)
    y = (top[:, None] + np.arange(rows) + 0.5 - centre[:, 1:]).astype(np.float32)
    distance = np.sqrt((x * x)[:, None, :] + (y * y)[:, :, None])
    distance -= np.float32(radius)
    np.abs(distance, out=distance)
    coverage = np.subtract(np.float32(half + 0.5), distance, out=distance)
    np.clip(coverage, 0.0, 1.0, out=coverage)
    _composite(frames, coverage, top, left, yuv)


def _text_sprite(font, text: str) -> np.ndarray:
    """(h, w) uint8 coverage of `text` as matplotlib's Agg renderer rasterises it."""
    from matplotlib.backends.backend_agg import get_hinting_flag

    font.clear()
    font.set_text(text, 0, flags=get_hinting_flag())
    font.draw_glyphs_to_bitmap(antialiased=True)
    return np.asarray(font.get_image()).copy()


class _Clock:
    """The "  12.34 s" clock at the upper right, drawn as matplotlib drew it (9 pt, right
    aligned): DejaVu's digits all have one advance, so each digit slot is a fixed column
    range; each slot's ten digits are rasterised once and copied into the frames."""

    FONT_SIZE = 9

    def __init__(self, fps: float, num_frames: int):
        from matplotlib.backends.backend_agg import get_hinting_flag
        from matplotlib.font_manager import FontProperties, findfont, get_font

        self.fps = fps
        self.font = get_font(findfont(FontProperties(size=self.FONT_SIZE)))
        self.font.set_size(self.FONT_SIZE, _DPI)
        self.length = max(len(self.text(frame)) for frame in (0, num_frames - 1))
        last = self.text(num_frames - 1).rjust(self.length)
        # every slot a leading blank or digit can take, as a digit
        template = "0" * (len(last) - len(last.lstrip())) + "".join("0" if c.isdigit() else c for c in last.lstrip())
        advances = [self.font.load_char(ord(c), flags=get_hinting_flag()).horiAdvance // 64 for c in template]
        self.pens = np.concatenate([[0], np.cumsum(advances)]).astype(int)
        self.template = template
        # glyphs fit in their advances, so a slot's column range of the whole string rendered
        # with digit d in every digit slot is digit d in that slot
        self.digits = np.stack([_text_sprite(self.font, template.replace("0", str(d))) for d in range(10)])
        self.slots = [i for i, c in enumerate(template) if c == "0"]

    def text(self, frame: int) -> str:
        return f"{frame / self.fps:6.2f} s"

    def strip(self, text: str) -> np.ndarray:
        """(h, w) coverage of `text` right-aligned in the template's width."""
        text = text.rjust(self.length)
        image = self.digits[0].copy()
        for i, c in enumerate(text):
            columns = slice(self.pens[i], self.pens[i + 1])
            image[:, columns] = self.digits[int(c), :, columns] if c.isdigit() else 0 if c == " " else image[:, columns]
        return image

    def place(self, reference: np.ndarray) -> None:
        """Position the strip so that its ink lands where matplotlib's rendering of the first
        frame's clock did (`reference`: (H, W) bool ink of that rendering)."""
        ink = self.strip(self.text(0)) > 96
        rows, columns = np.nonzero(ink)
        ref_rows, ref_columns = np.nonzero(reference)
        self.top = int(ref_rows.max() - rows.max())
        self.left = int(ref_columns.max() - columns.max())
        height, width = self.digits.shape[1:]
        if not (0 <= self.top and self.top + height <= HEIGHT and 0 <= self.left and self.left + width <= WIDTH):
            raise RuntimeError("the clock does not fit in the frame")

    def bake(self, luma: np.ndarray) -> np.ndarray:
        """Per digit slot (11, h, w) luma sprites over `luma` (the background's Y plane), index
        10 the background (a leading blank), with the fixed characters drawn into `luma`."""
        height, width = self.digits.shape[1:]
        region = luma[self.top:self.top + height, self.left:self.left + width]
        black = _hex_yuv("#000000")[0]
        fixed = self.strip(self.template)  # '.', ' s': the same in every frame
        for i in self.slots:
            fixed[:, self.pens[i]:self.pens[i + 1]] = 0
        base = region.astype(np.float64)
        region[...] = np.rint(base + (black - base) * fixed / 255.0).astype(np.uint8)
        base = region.astype(np.float64)
        self.sprites = []
        for i in self.slots:
            columns = slice(self.pens[i], self.pens[i + 1])
            alpha = np.concatenate([self.digits[:, :, columns], np.zeros_like(self.digits[:1, :, columns])]) / 255.0
            self.sprites.append(np.rint(base[:, columns] + (black - base[:, columns]) * alpha).astype(np.uint8))
        return luma

    def draw(self, frames: _Frames, first: int) -> None:
        texts = [self.text(frame).rjust(self.length) for frame in range(first, first + frames.count)]
        codes = np.frombuffer("".join(texts).encode("ascii"), np.uint8).reshape(frames.count, self.length)
        digits = np.where(codes == ord(" "), 10, codes.astype(np.int64) - ord("0"))
        luma = frames.luma()
        height = self.digits.shape[1]
        for slot, sprites in zip(self.slots, self.sprites):
            columns = slice(self.left + self.pens[slot], self.left + self.pens[slot + 1])
            luma[:, self.top:self.top + height, columns] = sprites[digits[:, slot]]


class _StickFigureVideo:
    """The still background drawn once by matplotlib and every moving part drawn per chunk of
    frames with numpy; `render(first, joints)` gives the (F, frame bytes) uint8 yuv420p of
    frames [first, first + F) from their (F, 24, 3) joints, the chunks in order."""

    def __init__(self, floor: float, fps: float, num_frames: int, title: str | None):
        self.fps = fps
        self.floor = floor
        self.camera = _Camera(floor)
        self.size = self.camera.size
        self.scale = PANEL / self.size  # pixels per metre
        self.parents = np.asarray(skeleton.SMPL_PARENTS[1:])
        self.colours = [_hex_yuv(colour) for colour in _bone_colours()]
        self.grey, self.dark = _hex_yuv(_FLOOR), _hex_yuv(_CENTRE)
        # the most floor marks a panel can hold
        self.num_marks = int(np.floor(self.size / FLOOR_SPACING)) + 2
        self.clock = _Clock(fps, num_frames)
        self.background = self._background(title)

    def _background(self, title: str | None) -> np.ndarray:
        """The still parts in one frame's yuv420p bytes, drawn by matplotlib (Agg)."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        # a bare Agg canvas: no pyplot, so no global figure registry or GUI backend involved
        figure = Figure(figsize=(WIDTH / _DPI, HEIGHT / _DPI), dpi=_DPI)
        FigureCanvasAgg(figure)
        figure.patch.set_facecolor("white")
        for index, (name, _, _) in enumerate(VIEWS):
            axes = figure.add_axes([PANEL_LEFTS[index] / WIDTH, (HEIGHT - PANEL_TOP - PANEL) / HEIGHT,
                                    PANEL / WIDTH, PANEL / HEIGHT])
            axes.set_xticks([])
            axes.set_yticks([])
            axes.set_title(name, fontsize=9)
        if title:
            figure.text(0.5, 1 - 12 / HEIGHT, title, ha="center", va="center", fontsize=10)
        clock = figure.text(1 - 10 / WIDTH, 1 - 12 / HEIGHT, self.clock.text(0), ha="right", va="center",
                            fontsize=self.clock.FONT_SIZE)
        figure.canvas.draw()
        with_clock = np.asarray(figure.canvas.buffer_rgba())[..., :3].astype(np.int64)
        clock.remove()
        figure.canvas.draw()
        rgb = np.asarray(figure.canvas.buffer_rgba())[..., :3].astype(np.float64)
        self.clock.place(np.abs(with_clock - rgb).sum(axis=-1) > 300)
        yuv = rgb_to_yuv(rgb)
        luma = np.clip(np.rint(yuv[..., 0]), 0, 255).astype(np.uint8)
        luma = self.clock.bake(luma)
        # chroma of each 2x2 block: the mean of its pixels'
        chroma = yuv[..., 1:].reshape(HEIGHT // 2, 2, WIDTH // 2, 2, 2).mean(axis=(1, 3))
        chroma = np.clip(np.rint(chroma), 0, 255).astype(np.uint8)
        return np.concatenate([luma.reshape(-1), chroma[..., 0].reshape(-1), chroma[..., 1].reshape(-1)])

    def render(self, first: int, joints: np.ndarray) -> np.ndarray:
        count = len(joints)
        frames = _Frames(self.background, count)
        bottom = PANEL_TOP + PANEL
        views = _projections(joints)
        for panel_left, points, (x0, y0) in zip(PANEL_LEFTS, views, self.camera.corners(views)):
            corner_x, corner_y = x0[:, None], y0[:, None]
            # metres in the panel -> pixels: column from the panel's left, row up from its bottom
            columns = panel_left + (points[:, :, 0] - corner_x) * self.scale
            rows = bottom - (points[:, :, 1] - corner_y) * self.scale
            pixels = np.stack([columns, rows], axis=-1)  # (F, 24, 2)
            # horizontal and vertical lines snapped to pixel centres, as matplotlib snaps them
            floor_row = np.floor(bottom - (self.floor - corner_y[:, 0]) * self.scale) + 0.5
            # under the figure: the floor line across the panel and the marks below it
            line = np.stack([np.full(count, panel_left - 2.0), floor_row], axis=-1)
            draw_segments(frames, line, line + [PANEL + 4.0, 0.0], FLOOR_WIDTH, self.grey, panel_left, chroma=False)
            first_mark = np.ceil(x0 / FLOOR_SPACING) * FLOOR_SPACING
            for k in range(self.num_marks):
                mark = first_mark + k * FLOOR_SPACING
                visible = mark <= x0 + self.size + 1e-9
                column = np.floor(panel_left + (mark - x0) * self.scale) + 0.5
                top = np.stack([np.where(visible, column, -1e6), floor_row], -1)
                draw_segments(frames, top, top + [0.0, 0.04 * PANEL], FLOOR_WIDTH, self.grey, panel_left,
                              chroma=False)
            # the bones in skeleton order (each over the ones before), then the head
            for bone, joint in enumerate(range(1, skeleton.NUM_JOINTS)):
                draw_segments(frames, pixels[:, self.parents[bone]], pixels[:, joint], BONE_WIDTH, self.colours[bone],
                              panel_left)
            draw_rings(frames, pixels[:, HEAD], HEAD_RADIUS * self.scale, HEAD_WIDTH, self.dark, panel_left)
        self.clock.draw(frames, first)
        return frames.buffer


# the fast AAC coder: 40 % less encoder CPU than the default two-loop search, at 128 kb/s
AAC = ["-c:a", "aac", "-aac_coder", "fast", "-b:a", "128k"]


def holds_aac(path) -> bool:
    """Whether the audio file at `path` is an AAC stream (in ffmpeg's listing of it), which a
    video muxes as it is instead of encoding it again."""
    listing = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                             capture_output=True, text=True, errors="replace").stderr
    return re.search(r"Stream #0:\d+.*: Audio: aac", listing) is not None


def _ffmpeg_failed(output, music_path, stderr: str, status: int) -> ExportError:
    """The ExportError of an ffmpeg run that wrote `output`: its last line of error output."""
    lines = stderr.strip().splitlines()
    where = f" (music {music_path})" if music_path is not None else ""
    return ExportError(f"{output}: ffmpeg failed{where}: {lines[-1] if lines else f'exit {status}'}")


def _ffmpeg(*arguments: str) -> list[str]:
    return [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y", *arguments]


def _encoder_command(output: Path, fps: float, faststart: bool) -> list[str]:
    """ffmpeg reading raw yuv420p frames from its stdin and writing them as H.264 into `output`."""
    # the frames are BT.601 limited range (rgb_to_yuv): said in the stream, so that players
    # that would guess BT.709 do not shift the colours
    # subme=1 (veryfast's is 2): 15 % less encoder CPU for 2 % more bytes on these figures
    return _ffmpeg("-f", "rawvideo", "-pix_fmt", "yuv420p", "-s", f"{WIDTH}x{HEIGHT}", "-framerate", f"{fps}",
                   "-i", "pipe:0", "-c:v", "libx264", "-preset", "veryfast", "-x264-params", "subme=1",
                   "-crf", "23", "-pix_fmt", "yuv420p", "-colorspace", "smpte170m", "-color_range", "tv",
                   *(["-movflags", "+faststart"] if faststart else []), "-f", "mp4", str(output))


class _Writer(threading.Thread):
    """Writes queued chunks to a pipe, so that drawing the next chunk overlaps the encoder
    reading this one; after a broken pipe (ffmpeg stopped) it drops what comes."""

    def __init__(self, pipe):
        super().__init__(daemon=True)
        self.pipe = pipe
        self.chunks: queue.Queue = queue.Queue(maxsize=2)
        self.broken = False

    def run(self) -> None:
        while (chunk := self.chunks.get()) is not None:
            if not self.broken:
                try:
                    self.pipe.write(memoryview(chunk).cast("B"))
                except (BrokenPipeError, ValueError, OSError):
                    self.broken = True


class VideoStream:
    """A stick-figure mp4 written while its dance is still being made: `add` each next run of
    (F, 24, 3) FK joints (metres, y up) at `fps`, in order, and `close` when all `num_frames`
    have come. Frames are drawn as they arrive and piped to an ffmpeg encoder, a process of its
    own, so the drawing and the encoding overlap the work that makes the next frames (the
    rollout). The music (`music_path`) is encoded as AAC by a second ffmpeg from the start (an
    AAC file is taken as it is) and muxed in by `close`, cut to the dance's num_frames / fps.

    The mp4 appears at `path` only when `close` succeeds: an error, an interruption, `abort`,
    or leaving a `with` block on an exception leaves no file (ExportError naming `path` for bad
    joints, too many or too few frames, a missing music file or an ffmpeg failure).
    """

    def __init__(self, path, num_frames: int, fps: float, music_path=None, title: str | None = None,
                 progress: bool = True):
        self.path = Path(path)
        if not fps > 0:
            raise ExportError(f"{self.path}: fps must be positive, got {fps}")
        if isinstance(num_frames, bool) or int(num_frames) != num_frames or num_frames < 1:
            raise ExportError(f"{self.path}: num_frames must be a positive integer, got {num_frames!r}")
        self.music = None if music_path is None else Path(music_path)
        if self.music is not None and not self.music.is_file():
            raise ExportError(f"{self.music}: music file not found")
        self.fps, self.num_frames, self.title = fps, int(num_frames), title
        self.pending: list[np.ndarray] = []  # joints not drawn yet (the floor needs the first second)
        self.received = self.drawn = 0
        self.video = None
        self.stack = contextlib.ExitStack()
        self.processes: list[subprocess.Popen] = []
        try:
            self.temporary = self.stack.enter_context(atomic_path(self.path, keep_suffix=True))
            self.bar = self.stack.enter_context(progress_bar(total=self.num_frames, enabled=progress,
                                                             desc=f"video {self.path.name}", unit="frame",
                                                             leave=False))
            self.log = self.stack.enter_context(tempfile.TemporaryFile())
            if self.music is None:
                self.soundtrack, encoded = None, self.temporary
            else:
                folder = Path(self.stack.enter_context(tempfile.TemporaryDirectory(prefix="rd_jax_video_")))
                encoded = folder / "video.mp4"
                self.soundtrack = self.music
                if not holds_aac(self.music):
                    self.soundtrack = folder / "soundtrack.m4a"
                    self.audio_log = self.stack.enter_context(tempfile.TemporaryFile())
                    self.audio = self._start(_ffmpeg("-i", str(self.music), "-map", "0:a:0", *AAC,
                                                     "-t", f"{self.duration:.6f}", "-f", "mp4", str(self.soundtrack)),
                                             stdin=subprocess.DEVNULL, stderr=self.audio_log)
            self.encoded = encoded
            self.encoder = self._start(_encoder_command(encoded, fps, faststart=self.music is None),
                                       stdin=subprocess.PIPE, stderr=self.log)
            self.writer = _Writer(self.encoder.stdin)
            self.writer.start()
        except BaseException:
            self.abort()
            raise

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps

    def _start(self, command, **pipes) -> subprocess.Popen:
        process = subprocess.Popen(command, **pipes)
        self.processes.append(process)
        return process

    def add(self, joints) -> None:
        """Draw and queue the next (F, 24, 3) joints (F may be 0)."""
        try:
            joints = np.asarray(joints, dtype=np.float64)
            if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
                raise ExportError(f"{self.path}: expected joints of shape (T, 24, 3), got {joints.shape}")
            if not np.isfinite(joints).all():
                raise ExportError(f"{self.path}: joints contain NaN or infinity")
            if self.received + len(joints) > self.num_frames:
                raise ExportError(f"{self.path}: more than the {self.num_frames} frames announced")
            self.received += len(joints)
            self.pending.append(joints)
            self._draw(final=self.received == self.num_frames)
        except BaseException:
            self.abort()
            raise

    def _draw(self, final: bool) -> None:
        """Draw what has come in chunks of CHUNK frames counted from the first (the last one
        shorter): the frames come out as they would from the whole dance at once."""
        waiting = self.received - self.drawn
        if self.video is None:
            first_second = max(1, int(round(self.fps)))
            if waiting < min(first_second, self.num_frames):
                return
            joints = np.concatenate(self.pending)
            # the floor: the lowest joint over the first second (the seed stands on it)
            self.video = _StickFigureVideo(float(joints[:first_second, :, 1].min()), self.fps, self.num_frames,
                                           self.title)
        if waiting < CHUNK and not (final and waiting):
            return
        joints = np.concatenate(self.pending)
        count = len(joints) if final else len(joints) // CHUNK * CHUNK
        for first in range(0, count, CHUNK):
            if self.writer.broken:
                raise self._failure()  # ffmpeg stopped early
            chunk = joints[first:min(first + CHUNK, count)]
            self.writer.chunks.put(self.video.render(self.drawn, chunk))
            self.drawn += len(chunk)
            self.bar.update(len(chunk))
        self.pending = [joints[count:]]

    def _failure(self) -> ExportError:
        """ffmpeg's error of the encoder (after it stopped)."""
        status = self.encoder.wait()
        self.log.seek(0)
        return _ffmpeg_failed(self.path, self.music, self.log.read().decode(errors="replace"), status)

    def close(self) -> Path:
        """Finish the encoding, mux the music and move the mp4 into place -> its path."""
        try:
            if self.received != self.num_frames:
                raise ExportError(f"{self.path}: {self.received} of the {self.num_frames} frames announced came")
            self._stop_writer()
            if self.encoder.wait() != 0:
                raise self._failure()
            if self.music is not None:
                if self.soundtrack != self.music and self.audio.wait() != 0:
                    self.audio_log.seek(0)
                    raise _ffmpeg_failed(self.path, self.music, self.audio_log.read().decode(errors="replace"),
                                         self.audio.returncode)
                # -t trims the music to the dance; the video stream has exactly that length already
                mux = subprocess.run(_ffmpeg("-i", str(self.encoded), "-i", str(self.soundtrack), "-map", "0:v:0",
                                             "-map", "1:a:0", "-c", "copy", "-t", f"{self.duration:.6f}",
                                             "-movflags", "+faststart", "-f", "mp4", str(self.temporary)),
                                     capture_output=True, text=True, errors="replace")
                if mux.returncode != 0:
                    raise _ffmpeg_failed(self.path, self.music, mux.stderr, mux.returncode)
        except BaseException:
            self.abort()
            raise
        self.stack.close()  # the temporary becomes `path`
        return self.path

    def _stop_writer(self) -> None:
        writer = getattr(self, "writer", None)
        if writer is not None and writer.is_alive():
            writer.chunks.put(None)
            writer.join()
        encoder = getattr(self, "encoder", None)
        if encoder is not None:
            try:
                encoder.stdin.close()
            except (BrokenPipeError, OSError):
                pass

    def abort(self) -> None:
        """Stop the encoders and remove every file written so far (nothing is left)."""
        for process in self.processes:
            process.kill()  # no use encoding what is queued
        if getattr(self, "writer", None) is not None and self.writer.is_alive():
            self.writer.broken = True  # drop what is queued
        self._stop_writer()
        for process in self.processes:
            process.wait()
        self.stack.__exit__(ExportError, ExportError("aborted"), None)  # the temporary is removed

    def __enter__(self) -> "VideoStream":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is not None:
            self.abort()


def write_stick_figure_video(path, joints, fps: float, music_path=None, title: str | None = None,
                             progress: bool = True) -> Path:
    """Render (T, 24, 3) FK joints (metres, y up) at `fps` to an H.264 mp4 at `path`.

    With `music_path` the audio is encoded as AAC (muxed as it is when it is AAC already) and
    cut to the dance length T / fps: a VideoStream given every frame at once.
    Raises ExportError naming the file for bad joints, a missing music file or an ffmpeg failure
    (which includes music ffmpeg cannot decode); no partial mp4 is left behind.
    """
    path = Path(path)
    joints = np.asarray(joints, dtype=np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3) or len(joints) == 0:
        raise ExportError(f"{path}: expected joints of shape (T, 24, 3) with T > 0, got {joints.shape}")
    if not np.isfinite(joints).all():
        raise ExportError(f"{path}: joints contain NaN or infinity")
    stream = VideoStream(path, len(joints), fps, music_path=music_path, title=title, progress=progress)
    stream.add(joints)
    return stream.close()
