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
