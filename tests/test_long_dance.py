"""rd_jax.evaluation.long_dance: the long-dance measures on joints with known answers, and
experiments/long_dance.py on a short run of the demo's code."""
import json
import pathlib
import sys

import numpy as np
import pytest

from rd_jax import motion, skeleton
from rd_jax.evaluation import long_dance

FPS = motion.FPS
REST = skeleton.rest_joint_positions()


def standing(frames: int, height: float = 0.0) -> np.ndarray:
    """(T, 24, 3) rest-pose joints, pelvis `height` above the rest pose."""
    joints = np.repeat(REST[None], frames, axis=0).copy()
    joints[..., 1] += height
    return joints


def pulsing(frames: int, period: int, phase: int = 0, amplitude: float = 0.1) -> np.ndarray:
    """Standing joints whose arms swing with a speed minimum (a kinematic beat) every `period`
    frames at frames phase, phase + period, ...: the arms' height turns around half a frame
    before each of them, so the step into that frame is the slowest."""
    joints = standing(frames)
    t = np.arange(frames)
    swing = amplitude * np.cos(2 * np.pi * (t - phase + 0.5) / (2 * period))
    joints[:, 16:, 1] += swing[:, None]
    return joints


def test_window_speeds_of_a_body_that_freezes():
    joints = pulsing(40 + 3 * 400, period=10)
    joints[40 + 400:] = joints[40 + 400]  # frozen after the first 20 s window
    m = long_dance.long_dance_measures(joints, np.arange(0, len(joints), 10))
    assert len(m["window_speed_m_s"]) == 3
    assert m["window_speed_m_s"][0] > 0.05
    assert m["window_speed_m_s"][1] < 1e-3 * m["window_speed_m_s"][0]  # one moving step at the seam at most
    assert m["window_speed_min_ratio"] < 0.01
    assert not long_dance.passes(m)["window_speed"]


def test_a_known_swing_speed():
    """Arms (8 joints of 24) moving at exactly v m/s give a mean root-relative joint speed of v/3."""
    joints = standing(40 + 400)
    joints[:, 16:, 0] += 0.5 / FPS * np.arange(len(joints))[:, None]  # 0.5 m/s along x
    m = long_dance.long_dance_measures(joints, np.arange(0, len(joints), 10))
    assert m["window_speed_m_s"] == pytest.approx([0.5 * 8 / 24])


def test_travel_from_where_the_seed_ended_max_and_final():
    joints = standing(40 + 100)
    path = np.concatenate([np.linspace(0, 6.0, 50), np.linspace(6.0, 3.0, 50)])
    joints[40:, :, 0] += path[:, None]
    joints[40:, :, 2] += 0.0
    joints[:40, :, 0] -= np.linspace(2.0, 0.0, 40)[:, None]  # the seed walked in; it ends at x = 0
    m = long_dance.long_dance_measures(joints, [])
    assert m["travel_max_m"] == pytest.approx(6.0)
    assert m["travel_final_m"] == pytest.approx(3.0)
    assert not long_dance.passes(m)["travel"]


def test_velocity_coherence_tells_a_swing_from_a_tremble():
    """The same arm speed as a smooth swing (consecutive velocities nearly parallel) and as a
    tremble (reversing every frame)."""
    smooth = pulsing(40 + 400, period=20)
    assert long_dance.velocity_coherence(smooth) > 0.9
    trembling = standing(40 + 400)
    trembling[:, 16:, 1] += 0.01 * (-1.0) ** np.arange(len(trembling))[:, None]
    assert long_dance.velocity_coherence(trembling) == pytest.approx(-1.0)
    assert long_dance.long_dance_measures(trembling, [])["velocity_coherence"] == pytest.approx(-1.0)
    assert long_dance.velocity_coherence(standing(50)) == 0.0


def test_pose_spread_tells_a_swing_through_poses_from_a_trembling_stance():
    """Arms (8 joints of 24) swinging up and down by ±a spread a / √2 each (a sinusoid's
    standard deviation), 8/24 of that over the body; the same arms trembling by ±1 cm every
    frame move faster and spread 30 times less."""
    swing = pulsing(40 + 800, period=10, amplitude=0.1)
    m = long_dance.long_dance_measures(swing, [])
    assert m["pose_spread_median_m"] == pytest.approx(8 / 24 * 0.1 / np.sqrt(2), rel=1e-3)
    np.testing.assert_allclose(long_dance.pose_spread(swing[40:], 80), 8 / 24 * 0.1 / np.sqrt(2), rtol=1e-3)
    trembling = standing(40 + 800)
    trembling[:, 16:, 1] += 0.01 * (-1.0) ** np.arange(len(trembling))[:, None]
    t = long_dance.long_dance_measures(trembling, [])
    assert t["window_speed_m_s"][0] > m["window_speed_m_s"][0]
    assert t["pose_spread_median_m"] == pytest.approx(8 / 24 * 0.01, rel=1e-6)
    assert long_dance.long_dance_measures(standing(40 + 100), [])["pose_spread_median_m"] < 1e-12
    assert "pose spread 0.024 m" in long_dance.format_measures("swing", m)


def test_foot_slide_of_a_figure_gliding_on_its_feet_and_of_one_walking_in_place():
    """A standing figure carried along at 0.5 m/s slides its feet on the floor at 0.5 m/s; the
    same figure standing still, or lifting its feet while it moves, slides none."""
    frames = 40 + 200
    gliding = standing(frames)
    gliding[..., 0] += 0.5 / FPS * np.arange(frames)[:, None]
    slide, share = long_dance.foot_slide(gliding)
    assert slide == pytest.approx(0.5, rel=1e-6) and share == 1.0
    assert long_dance.long_dance_measures(gliding, [])["foot_slide_m_s"] == pytest.approx(0.5, rel=1e-6)
    assert long_dance.foot_slide(standing(frames)) == (0.0, 1.0)
    lifted = gliding.copy()
    lifted[:, 10:12, 1] += 0.1  # both feet above the lowest joint (the ankles are lower now)
    assert long_dance.foot_slide(lifted) == (0.0, 0.0)


def test_tilt_pelvis_height_and_sinking_of_a_figure_lying_down():
    joints = standing(40 + 200, height=1.0)
    lie = skeleton.axis_angle_to_matrix(np.array([np.pi / 2, 0.0, 0.0]))  # pitched forward 90 degrees
    pelvis = joints[0, 0]
    lying = (joints[100:] - pelvis) @ lie.T + pelvis
    lying[..., 1] -= 1.2  # and 1.2 m lower: its lowest joint goes below the seed's floor
    joints[100:] = lying
    m = long_dance.long_dance_measures(joints, [])
    rest_tilt = long_dance.torso_tilt_deg(REST[None])[0]
    lying_tilt = long_dance.torso_tilt_deg(lying[:1])[0]
    assert lying_tilt > 80
    # 60 standing frames of 200, 140 lying: the median is a lying frame
    assert m["torso_tilt_median_deg"] == pytest.approx(lying_tilt, abs=1e-6)
    assert m["torso_tilt_max_deg"] == pytest.approx(max(rest_tilt, lying_tilt), abs=1e-6)
    standing_height = REST[0, 1] - REST[:, 1].min()
    lying_height = lying[0, 0, 1] - lying[0, :, 1].min()
    assert standing_height > 0.8 and lying_height < 0.3
    assert m["pelvis_height_p5_m"] == pytest.approx(lying_height, abs=1e-6)
    floor = joints[:40, :, 1].min()
    assert m["sink_below_floor_m"] == pytest.approx(floor - lying[..., 1].min(), abs=1e-6)
    result = long_dance.passes(m)
    assert not result["torso_tilt"] and not result["pelvis_height"] and not result["all"]


def test_beat_alignment_on_and_off_the_beat():
    """A dance whose speed minima fall on the beats scores ~1 and its shifted beats clearly less;
    the same beats against a dance half a period off score low."""
    period = 10
    joints = pulsing(40 + 800, period=period, phase=0)
    beats = np.arange(0, len(joints), period)
    on = long_dance.long_dance_measures(joints, beats)
    assert on["beat_align"] > 0.95
    assert on["beat_align_shifted"] < 0.5
    assert long_dance.passes(on)["beat_align"]
    off = long_dance.long_dance_measures(joints, beats + period // 2)
    assert off["beat_align"] < 0.05
    assert not long_dance.passes(off)["beat_align"]
    # the random shifts are seeded: same numbers again, other numbers with another seed
    assert long_dance.long_dance_measures(joints, beats)["beat_align_shifted"] == on["beat_align_shifted"]
    other = long_dance.long_dance_measures(joints, beats, seed=1)["beat_align_shifted"]
    assert other != on["beat_align_shifted"]


def test_beat_alignment_by_lag_peaks_at_the_dances_delay():
    """Speed minima 3 frames after every beat: BeatAlign against the beats moved 3 frames later
    is the highest of all the lags, and equals the score of beats put there by hand."""
    period = 12
    joints = pulsing(40 + 800, period=period, phase=3)
    beats = np.arange(0, len(joints), period)
    by_lag = long_dance.long_dance_measures(joints, beats)["beat_align_by_lag"]
    assert list(by_lag) == [str(lag) for lag in range(-6, 7)]
    assert max(by_lag, key=by_lag.get) == "3" and by_lag["3"] > 0.95 and by_lag["0"] < 0.2
    assert by_lag["3"] == long_dance.long_dance_measures(joints, beats + 3)["beat_align"]


def test_shifted_beats_move_by_a_fraction_of_the_period():
    np.testing.assert_array_equal(long_dance.shifted_beats([0, 10, 20, 30], 35, 0.5), [5, 15, 25])


def test_a_healthy_dance_passes_every_target():
    period = 10
    joints = pulsing(40 + 800, period=period, amplitude=0.6)
    m = long_dance.long_dance_measures(joints, np.arange(0, len(joints), period))
    assert long_dance.passes(m) == {key: True for key in ("window_speed", "travel", "torso_tilt", "pelvis_height",
                                                         "beat_align", "all")}
    assert "all targets met" in long_dance.format_measures("dance", m)


def test_bad_joints_raise():
    with pytest.raises(ValueError, match=r"\(T, 24, 3\)"):
        long_dance.long_dance_measures(np.zeros((100, 17, 3)), [])
    with pytest.raises(ValueError, match="no generated part"):
        long_dance.long_dance_measures(standing(40), [])
    joints = standing(100)
    joints[50, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        long_dance.long_dance_measures(joints, [])


def test_script_runs_the_demo_and_reports_the_measures(tiny_checkpoint, tmp_path, capsys):
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
    import long_dance as script

    from rd_jax.bundled import MUSIC_DIR
    out = tmp_path / "report.json"
    assert script.main(["--model", str(tiny_checkpoint), "--music", str(MUSIC_DIR / "loop_tabla.flac"),
                        "--seconds", "4", "--out", str(tmp_path / "dances"), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    (song,) = report["songs"]
    joints = np.load(song["files"]["joints"])
    assert joints.shape == (80, 24, 3)
    assert song["measures"]["seconds"] == 4.0
    assert set(song["passes"]) == {"window_speed", "travel", "torso_tilt", "pelvis_height", "beat_align", "all"}
    assert "BeatAlign" in capsys.readouterr().out
