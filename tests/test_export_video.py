"""Stick-figure mp4: length, frame rate, audio stream, picture content, errors, interruption."""
import os
import pathlib
import re
import signal
import subprocess
import sys
import time

import chex
import imageio_ffmpeg
import numpy as np
import pytest
import soundfile

from rd_jax import motion, skeleton
from rd_jax.export import ExportError, write_stick_figure_video
from rd_jax.export import video
from rd_jax.export.video import HEIGHT, WIDTH

FPS = 20
REPO = pathlib.Path(__file__).resolve().parents[1]


def walking_joints(num_frames):
    """(T, 24, 3) FK joints of a figure swinging its legs while moving sideways."""
    phase = np.linspace(0, 4 * np.pi, num_frames)
    aa = np.zeros((num_frames, 24, 3))
    aa[:, 1, 0], aa[:, 2, 0] = 0.6 * np.sin(phase), -0.6 * np.sin(phase)
    root = np.stack([np.linspace(-1, 1, num_frames), np.zeros(num_frames), np.zeros(num_frames)], -1)
    return motion.frames_to_joints(motion.pack_frames(root, skeleton.axis_angle_to_matrix(aa)))


def probe(path):
    """`ffmpeg -i` stream listing (ffprobe is not shipped)."""
    result = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                            capture_output=True, text=True)
    return result.stderr


def decoded_audio_seconds(path, tmp_path):
    wav = tmp_path / "decoded.wav"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-i", str(path), "-map", "0:a",
                    str(wav)], check=True)
    samples, rate = soundfile.read(wav)
    return len(samples) / rate, samples


def read_rgb_frames(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    return meta, np.stack([np.frombuffer(frame, np.uint8).reshape(height, width, 3) for frame in reader])


@pytest.fixture(scope="module")
def music(tmp_path_factory):
    """5 s of a 440 Hz tone: longer than the dance, so the mp4 must cut it."""
    path = tmp_path_factory.mktemp("music") / "tone.wav"
    rate = 22050
    soundfile.write(path, 0.5 * np.sin(2 * np.pi * 440 * np.arange(5 * rate) / rate), rate)
    return path


@pytest.fixture(scope="module")
def video_with_music(tmp_path_factory, music):
    path = tmp_path_factory.mktemp("video") / "dance.mp4"
    return write_stick_figure_video(path, walking_joints(2 * FPS), FPS, music_path=music, title="walk",
                                    progress=False)


def test_two_second_video_has_every_frame_and_the_right_duration(video_with_music):
    frame_count, seconds = imageio_ffmpeg.count_frames_and_secs(str(video_with_music))
    assert frame_count == 40
    assert seconds == pytest.approx(2.0, abs=0.06)
    meta, frames = read_rgb_frames(video_with_music)
    assert meta["fps"] == pytest.approx(FPS)
    assert tuple(meta["size"]) == (WIDTH, HEIGHT)
    chex.assert_shape(frames, (40, HEIGHT, WIDTH, 3))


def test_music_is_muxed_as_aac_and_cut_to_the_dance(video_with_music, tmp_path):
    assert re.search(r"Stream #0:\d.*Audio: aac", probe(video_with_music))
    seconds, samples = decoded_audio_seconds(video_with_music, tmp_path)
    assert seconds == pytest.approx(2.0, abs=0.1)  # the source is 5 s long
    assert np.abs(samples).max() > 0.1  # the tone, not silence


def aac_packets(path, tmp_path):
    """The bytes of the file's AAC packets as they are stored (no decoding)."""
    raw = tmp_path / f"{path.stem}.aac"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-i", str(path), "-map", "0:a",
                    "-c", "copy", "-f", "adts", str(raw)], check=True)
    return raw.read_bytes()


def test_an_aac_soundtrack_is_muxed_as_it_is(music, tmp_path):
    """Music that is AAC already (an .m4a at 64 kb/s here) is copied into the video packet for
    packet, not encoded again; a WAV is encoded (at the video's 128 kb/s: other packets)."""
    track = tmp_path / "track.m4a"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i", str(music), "-c:a", "aac",
                    "-b:a", "64k", "-t", "2", str(track)], check=True)
    assert video.holds_aac(track)
    assert not video.holds_aac(music) and not video.holds_aac(tmp_path / "missing.wav")
    path = write_stick_figure_video(tmp_path / "dance.mp4", walking_joints(2 * FPS), FPS, music_path=track,
                                    progress=False)
    assert aac_packets(path, tmp_path) == aac_packets(track, tmp_path)
    seconds, samples = decoded_audio_seconds(path, tmp_path)
    assert seconds == pytest.approx(2.0, abs=0.1) and np.abs(samples).max() > 0.1
    from_wav = write_stick_figure_video(tmp_path / "from_wav.mp4", walking_joints(2 * FPS), FPS, music_path=music,
                                        progress=False)
    assert video.holds_aac(from_wav) and aac_packets(from_wav, tmp_path) != aac_packets(track, tmp_path)


def test_a_video_streamed_in_uneven_runs_is_the_video_drawn_whole(music, tmp_path):
    """VideoStream given the joints in runs of any length (the rollout's chunks; 0 too) draws
    the frames that one call with every frame draws: the camera follows, the floor and the
    clock carry over from run to run. Decoded by ffmpeg, the two mp4s are the same picture."""
    joints = walking_joints(80)
    joints[:, :, 0] += np.linspace(0, 6, 80)[:, None]  # far enough for the camera to follow
    whole = write_stick_figure_video(tmp_path / "whole.mp4", joints, FPS, music_path=music, title="walk",
                                     progress=False)
    with video.VideoStream(tmp_path / "streamed.mp4", len(joints), FPS, music_path=music, title="walk",
                           progress=False) as stream:
        for start, stop in [(0, 7), (7, 7), (7, 60), (60, 61), (61, 79), (79, 80)]:
            stream.add(joints[start:stop])
            assert not (tmp_path / "streamed.mp4").exists()
        streamed = stream.close()
    (_, frames), (_, again) = read_rgb_frames(whole), read_rgb_frames(streamed)
    chex.assert_shape(again, (80, HEIGHT, WIDTH, 3))
    assert np.array_equal(frames, again)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 100
    assert decoded_audio_seconds(streamed, tmp_path)[0] == pytest.approx(4.0, abs=0.1)  # of the 5 s tone


def test_the_camera_followed_in_runs_is_the_camera_followed_whole():
    """The panels' corners for a dance given in runs of frames (how VideoStream draws) are the
    corners for the whole dance: the camera's centres carry over from run to run."""
    joints = walking_joints(80)
    joints[:, :, 0] += np.linspace(0, 6, 80)[:, None]
    joints[:, :, 1] += np.linspace(0, 2, 80)[:, None]
    views = video._projections(joints)
    whole = video._Camera(0.0).corners(views)
    camera = video._Camera(0.0)
    runs = [camera.corners([view[start:stop] for view in views]) for start, stop in [(0, 7), (7, 48), (48, 80)]]
    for index in range(len(views)):
        for axis in (0, 1):
            np.testing.assert_array_equal(np.concatenate([run[index][axis] for run in runs]), whole[index][axis])
    assert np.ptp(whole[0][0]) > 4 and np.ptp(whole[0][1]) > 1  # it followed


def test_a_video_stream_that_does_not_end_as_announced_leaves_nothing(tmp_path):
    joints = walking_joints(30)
    stream = video.VideoStream(tmp_path / "short.mp4", 40, FPS, progress=False)
    stream.add(joints)
    with pytest.raises(ExportError, match="30 of the 40 frames"):
        stream.close()
    stream = video.VideoStream(tmp_path / "long.mp4", 20, FPS, progress=False)
    with pytest.raises(ExportError, match="more than the 20 frames"):
        stream.add(joints)
    with pytest.raises(ExportError, match="NaN or infinity"):
        with video.VideoStream(tmp_path / "nan.mp4", 30, FPS, progress=False) as stream:
            stream.add(np.full((30, 24, 3), np.nan))
    with pytest.raises(RuntimeError):
        with video.VideoStream(tmp_path / "failed.mp4", 30, FPS, progress=False) as stream:
            stream.add(joints[:25])
            raise RuntimeError("the rollout failed")
    stream = video.VideoStream(tmp_path / "aborted.mp4", 30, FPS, progress=False)
    stream.add(joints)
    stream.abort()
    with pytest.raises(ExportError, match="num_frames must be a positive integer"):
        video.VideoStream(tmp_path / "none.mp4", 0, FPS)
    assert list(tmp_path.iterdir()) == []


def test_no_audio_stream_without_music(tmp_path):
    path = write_stick_figure_video(tmp_path / "silent.mp4", walking_joints(10), FPS, progress=False)
    listing = probe(path)
    assert "Video: h264" in listing and "Audio:" not in listing
    assert imageio_ffmpeg.count_frames_and_secs(str(path))[0] == 10


def limb_pixels(frames):
    frames = frames.astype(int)
    blue = (frames[..., 2] > 150) & (frames[..., 0] < 100)  # left limbs
    red = (frames[..., 0] > 150) & (frames[..., 2] < 100)  # right limbs
    return blue, red


def test_frames_show_the_moving_figure_in_bone_colours(video_with_music):
    _, frames = read_rgb_frames(video_with_music)
    blue, red = limb_pixels(frames)
    assert blue[0].sum() > 100 and red[0].sum() > 100
    # the figure moves to the right of the front panel's screen (-x) as the root moves to +x,
    # within the camera's dead zone
    front = slice(0, WIDTH // 2)
    first, last = (np.argwhere(blue[i][:, front] | red[i][:, front])[:, 1].mean() for i in (0, -1))
    assert last < first - 20


PANELS = ((10, 310), (330, 630))  # pixel columns of the front and side panels (300 px squares)
PANEL_ROWS = (HEIGHT - 12 - 300, HEIGHT - 12)


def test_a_dance_that_travels_100_m_stays_in_view_at_a_fixed_scale(tmp_path):
    """Every second of a dance walking 100 m diagonally: in both panels the figure is inside the
    panel, away from its edges, and as tall as the same figure standing still."""
    seconds = 30
    joints = walking_joints(seconds * FPS)
    travel = np.linspace(0.0, 100.0 / np.sqrt(2.0), len(joints))
    joints[..., 0] += travel[:, None] - joints[:1, :1, 0]
    joints[..., 2] += travel[:, None]
    path = write_stick_figure_video(tmp_path / "far.mp4", joints, FPS, progress=False)
    _, frames = read_rgb_frames(path)
    blue, red = limb_pixels(frames[::FPS])
    heights = []
    for (left, right) in PANELS:
        for figure in (blue | red)[:, PANEL_ROWS[0]:PANEL_ROWS[1], left:right]:
            rows, columns = np.nonzero(figure)
            assert len(rows) > 100
            assert columns.min() > 20 and columns.max() < 280  # never at the panel's edges
            assert rows.min() > 10 and rows.max() < 290
            heights.append(rows.max() - rows.min())
    # a fixed scale: the limbs span the same part of the panel in every second, about half of it
    assert 0.3 * 300 < min(heights) and max(heights) < 0.8 * 300
    assert max(heights) - min(heights) < 0.15 * 300


def test_floor_marks_move_under_a_travelling_dancer(tmp_path):
    """The camera follows; the grey floor marks below the floor line slide the other way."""
    joints = walking_joints(4 * FPS)
    joints[..., 0] += np.linspace(0.0, 8.0, len(joints))[:, None]
    path = write_stick_figure_video(tmp_path / "marks.mp4", joints, FPS, progress=False)
    _, frames = read_rgb_frames(path)
    grey = np.all(np.abs(frames.astype(int) - 187) < 25, axis=-1)
    floor_row = np.bincount(np.argwhere(grey[0])[:, 0], minlength=HEIGHT).argmax()
    below = grey[:, floor_row + 3, PANELS[0][0]:PANELS[0][1]]  # the marks, under the front panel's floor
    assert below[0].any() and below[-1].any()
    assert not np.array_equal(below[0], below[-1])


def test_axes_are_fixed_for_the_whole_dance(video_with_music):
    """Panel frames and the floor line do not move: only the figure (and the clock) change."""
    _, frames = read_rgb_frames(video_with_music)
    grey = np.all(np.abs(frames.astype(int) - 187) < 25, axis=-1)  # the floor line #bbbbbb
    rows = [np.bincount(np.argwhere(g)[:, 0], minlength=HEIGHT).argmax() for g in grey]
    assert len(set(rows)) == 1


def posed_joints(num_frames):
    """(T, 24, 3) FK joints of a still figure turned 40 degrees (so the side view shows both
    sides apart), its left arm raised and its right knee bent."""
    aa = np.zeros((num_frames, 24, 3))
    aa[:, 0, 1] = 0.7  # the root turned about the vertical
    aa[:, 16, 2] = 0.9  # left shoulder
    aa[:, 5, 0] = 0.8  # right knee
    root = np.zeros((num_frames, 3))
    return motion.frames_to_joints(motion.pack_frames(root, skeleton.axis_angle_to_matrix(aa)))


def expected_pixels(joints):
    """Per panel (24, 2) (column, row) where the first frame's joints must be drawn, from the
    documented camera alone: a still dancer is filmed centred on the pelvis horizontally, with
    the floor (the lowest joint) a fifth up the panel, at PANEL pixels per 2 * VIEW_SCALE body
    heights."""
    size = 2 * video.VIEW_SCALE * video.body_height()
    scale = video.PANEL / size
    floor = joints[:, :, 1].min()
    pixels = []
    for (left, _), (_, axis, sign) in zip(PANELS, video.VIEWS):
        horizontal = sign * joints[0, :, axis]
        columns = left + video.PANEL / 2 + (horizontal - horizontal[0]) * scale
        rows = PANEL_ROWS[1] - 0.2 * video.PANEL - (joints[0, :, 1] - floor) * scale
        pixels.append(np.stack([columns, rows], axis=-1))
    return pixels, scale


def distance_to_segment(point, start, end):
    direction = end - start
    t = np.clip(np.dot(point - start, direction) / max(np.dot(direction, direction), 1e-12), 0, 1)
    return np.linalg.norm(point - start - t * direction)


def colour_class(rgb):
    r, g, b = (int(c) for c in rgb)
    if b > 140 and r < 90:
        return "left"
    if r > 160 and g < 90 and b < 90:
        return "right"
    if max(r, g, b) < 110:
        return "centre"
    if min(r, g, b) > 230:
        return "white"
    return "mixed"


def test_each_bone_is_drawn_in_its_colour_where_its_joints_project(tmp_path):
    """Decoded from the mp4: every point along every bone that is not near another bone is in
    that bone's side colour, the head's circle is where the head joint projects, and what is
    away from the figure, the floor and its marks is white."""
    joints = posed_joints(10)
    _, frames = read_rgb_frames(write_stick_figure_video(tmp_path / "pose.mp4", joints, FPS, progress=False))
    assert np.abs(frames[:, 30:].astype(int) - frames[:1, 30:]).max() <= 40  # a still figure (the clock aside)
    frame = frames[5]
    pixels, scale = expected_pixels(joints)
    left = {a for a, _ in skeleton.MIRROR_PAIRS}
    right = {b for _, b in skeleton.MIRROR_PAIRS}
    side = {j: "left" if j in left else "right" if j in right else "centre" for j in range(1, 24)}
    radius = video.HEAD_RADIUS * scale
    for points, (panel_left, panel_right) in zip(pixels, PANELS):
        bones = [(j, points[skeleton.SMPL_PARENTS[j]], points[j]) for j in range(1, 24)]
        checked = 0
        for joint, start, end in bones:
            for t in np.linspace(0.15, 0.85, 5):
                point = start + t * (end - start)
                others = [distance_to_segment(point, a, b) for j, a, b in bones if side[j] != side[joint]]
                head = abs(np.linalg.norm(point - points[video.HEAD]) - radius)
                if min(others) < 7 or head < 6:
                    continue
                column, row = (int(np.floor(v)) for v in point)
                assert colour_class(frame[row, column]) == side[joint], (joint, t, frame[row, column])
                checked += 1
        assert checked >= 40
        # the head: dark on its circle, away from the bones
        rings = 0
        for angle in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            point = points[video.HEAD] + radius * np.array([np.cos(angle), np.sin(angle)])
            if min(distance_to_segment(point, a, b) for _, a, b in bones) < 6:
                continue
            column, row = (int(np.floor(v)) for v in point)
            assert colour_class(frame[row, column]) == "centre", (angle, frame[row, column])
            rings += 1
        assert rings >= 8
        # white away from the figure, above the floor line
        floor_row = points[:, 1].max()
        rng = np.random.default_rng(0)
        whites = 0
        for column, row in zip(rng.uniform(panel_left + 3, panel_right - 3, 400),
                               rng.uniform(PANEL_ROWS[0] + 3, floor_row - 6, 400)):
            point = np.array([column, row])
            if (min(distance_to_segment(point, a, b) for _, a, b in bones) < 8
                    or abs(np.linalg.norm(point - points[video.HEAD]) - radius) < 6):
                continue
            assert colour_class(frame[int(row), int(column)]) == "white", (column, row)
            whites += 1
        assert whites > 200


def test_the_clock_digits_are_the_fonts_rendering_of_the_whole_text():
    """The clock is composed per digit slot; composed, it is matplotlib's font rasteriser's
    rendering of the whole string (so no digit pair is kerned or overlaps its slot)."""
    clock = video._Clock(FPS, 1000 * FPS)
    assert clock.length == 8
    for frame in [0, 1, 19, 20 * 7 + 3, 20 * 12 + 7, 20 * 98 + 19, 20 * 123 + 9, 20 * 456 + 17, 20 * 999 + 19]:
        text = clock.text(frame)
        full = video._text_sprite(clock.font, text.lstrip())
        strip = clock.strip(text)
        assert np.array_equal(strip[:, strip.shape[1] - full.shape[1]:], full), text
        assert not strip[:, :strip.shape[1] - full.shape[1]].any()
    digits = "".join(str(d) for d in range(10))
    for a, b in zip(digits, digits[1:] + digits[:1]):
        for text in (f"{a}{b}{a}.{b}{a} s", f"{b}{a}{b}.{a}{b} s"):
            assert np.array_equal(clock.strip(text), video._text_sprite(clock.font, text)), text


def test_the_clock_shows_the_time(video_with_music):
    """The clock region changes from frame to frame, and frames one second apart that show
    the same hundredths differ only in the seconds digit's columns."""
    _, frames = read_rgb_frames(video_with_music)
    region = frames[:, :24, WIDTH - 80:].astype(int).sum(-1)
    assert all(np.abs(region[i] - region[i + 1]).max() > 100 for i in range(len(region) - 1))
    changed = np.nonzero(np.abs(region[3] - region[3 + FPS]).max(axis=0) > 100)[0]
    assert 0 < changed.max() - changed.min() < 12  # one digit wide


def test_missing_music_and_bad_joints_raise_and_leave_nothing(tmp_path):
    with pytest.raises(ExportError, match="music file not found"):
        write_stick_figure_video(tmp_path / "a.mp4", walking_joints(4), FPS, music_path=tmp_path / "none.wav")
    with pytest.raises(ExportError, match=r"\(T, 24, 3\)"):
        write_stick_figure_video(tmp_path / "b.mp4", np.zeros((4, 17, 3)), FPS)
    joints = walking_joints(4)
    joints[1, 3, 0] = np.inf
    with pytest.raises(ExportError, match="NaN or infinity"):
        write_stick_figure_video(tmp_path / "c.mp4", joints, FPS)
    assert list(tmp_path.iterdir()) == []


def test_undecodable_music_fails_cleanly(tmp_path):
    bogus = tmp_path / "bogus.wav"
    bogus.write_bytes(b"not audio at all" * 10)
    with pytest.raises(ExportError, match="ffmpeg failed.*bogus.wav"):
        write_stick_figure_video(tmp_path / "d.mp4", walking_joints(4), FPS, music_path=bogus, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bogus.wav"]


def test_what_a_killed_write_leaves_is_removed_by_the_next_write(tmp_path):
    """SIGKILL (to the writer and its ffmpeg) mid-video leaves the hidden temporary
    `.dance.mp4.<pid>-<hex>.tmp.mp4`, never a partial dance.mp4; writing dance.mp4 again
    removes it."""
    script = ("import sys\n"
              "from rd_jax.export import write_stick_figure_video\n"
              "from test_export_video import walking_joints\n"
              "write_stick_figure_video(sys.argv[1], walking_joints(2000), 20, progress=False)\n")
    writer = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "dance.mp4")], cwd=REPO,
                              env={**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{REPO / 'tests'}"},
                              start_new_session=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".dance.mp4.*.tmp.mp4")):
        assert writer.poll() is None, "the writer ended before it could be killed"
        assert time.monotonic() < deadline, "no temporary appeared"
        time.sleep(0.05)
    os.killpg(writer.pid, signal.SIGKILL)
    writer.wait()
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and re.fullmatch(rf"\.dance\.mp4\.{writer.pid}-[0-9a-f]{{8}}\.tmp\.mp4", left[0]), left
    write_stick_figure_video(tmp_path / "dance.mp4", walking_joints(4), FPS, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["dance.mp4"]


def test_an_interrupted_write_stops_ffmpeg_and_leaves_nothing(tmp_path):
    """Ctrl-C (SIGINT) while the frames are being piped (by the writer thread, to ffmpeg):
    KeyboardInterrupt reaches the caller, the process ends (no thread or pipe left waiting),
    and neither dance.mp4 nor its temporary is left."""
    script = ("import sys, time\n"
              "from rd_jax.export import write_stick_figure_video\n"
              "from test_export_video import walking_joints\n"
              "try:\n"
              "    write_stick_figure_video(sys.argv[1], walking_joints(20000), 20, progress=False)\n"
              "except KeyboardInterrupt:\n"
              "    print('interrupted', flush=True)\n"
              "    sys.exit(130)\n")
    writer = subprocess.Popen([sys.executable, "-c", script, str(tmp_path / "dance.mp4")], cwd=REPO,
                              env={**os.environ, "PYTHONPATH": f"{REPO}{os.pathsep}{REPO / 'tests'}"},
                              stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".dance.mp4.*.tmp.mp4")):
        assert writer.poll() is None, "the writer ended before it could be interrupted"
        assert time.monotonic() < deadline, "no temporary appeared"
        time.sleep(0.05)
    time.sleep(0.5)  # well into the frames
    writer.send_signal(signal.SIGINT)
    out, _ = writer.communicate(timeout=60)
    assert writer.returncode == 130 and "interrupted" in out
    assert list(tmp_path.iterdir()) == []
