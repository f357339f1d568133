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
    """Arms (8 joints of 24) swinging up and down by ±a: each arm joint's height spreads a / √2
    (a sinusoid's standard deviation) and its other two coordinates not at all, so the mean over
    joints and axes is 8/24 x a / √2 / 3 (the older norm measure 8/24 x a / √2); the same arms
    trembling by ±1 cm every frame move faster and spread 30 times less."""
    swing = pulsing(40 + 800, period=10, amplitude=0.1)
    m = long_dance.long_dance_measures(swing, [])
    assert m["pose_spread_median_m"] == pytest.approx(8 / 24 * 0.1 / np.sqrt(2) / 3, rel=1e-3)
    assert m["pose_spread_norm_median_m"] == pytest.approx(8 / 24 * 0.1 / np.sqrt(2), rel=1e-3)
    np.testing.assert_allclose(long_dance.pose_spread(swing[40:], 80), 8 / 24 * 0.1 / np.sqrt(2) / 3, rtol=1e-3)
    trembling = standing(40 + 800)
    trembling[:, 16:, 1] += 0.01 * (-1.0) ** np.arange(len(trembling))[:, None]
    t = long_dance.long_dance_measures(trembling, [])
    assert t["window_speed_m_s"][0] > m["window_speed_m_s"][0]
    assert t["pose_spread_median_m"] == pytest.approx(8 / 24 * 0.01 / 3, rel=1e-6)
    assert long_dance.long_dance_measures(standing(40 + 100), [])["pose_spread_median_m"] < 1e-12
    assert "pose spread 0.008 m" in long_dance.format_measures("swing", m)


def test_pose_spread_averages_the_axes_of_a_diagonal_swing():
    """Every joint moving along (1, 1, 0) / √2 by ±a: two coordinates spread a / 2 each, the third
    none, so the pose spread is a / 3 (each joint's std vector has norm a / √2)."""
    joints = standing(40 + 400)
    swing = 0.3 * np.sin(2 * np.pi * np.arange(len(joints)) / 20)  # period 1 s, 4 per 4-s window
    joints[:, 1:, 0] += swing[:, None] / np.sqrt(2)
    joints[:, 1:, 1] += swing[:, None] / np.sqrt(2)
    spread = long_dance.pose_spread(joints[40:], 80)
    np.testing.assert_allclose(spread, 23 / 24 * 0.3 / np.sqrt(2) / np.sqrt(2) * 2 / 3, rtol=1e-6)
    np.testing.assert_allclose(long_dance.pose_spread_norm(joints[40:], 80), 23 / 24 * 0.3 / np.sqrt(2), rtol=1e-6)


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


def test_tilt_95th_percentile_of_a_dance_that_leans_more_and_more():
    """A figure whose neck stands straight above its pelvis, pitched forward by 0.1 deg more
    every generated frame (0 .. 39.9 deg over 400 frames): its tilt is exactly that angle, so
    the median is 19.95 deg and the 95th percentile 37.905 deg (numpy's linear interpolation)."""
    joints = standing(40 + 400)
    joints[:, 12, [0, 2]] = joints[:, 0, [0, 2]]  # the neck over the pelvis: a tilt of 0 at rest
    pelvis = joints[0, 0]
    for k in range(400):
        turn = skeleton.axis_angle_to_matrix(np.array([np.radians(0.1 * k), 0.0, 0.0]))
        joints[40 + k] = (joints[40 + k] - pelvis) @ turn.T + pelvis
    m = long_dance.long_dance_measures(joints, [])
    assert m["torso_tilt_median_deg"] == pytest.approx(19.95, abs=1e-6)
    assert m["torso_tilt_p95_deg"] == pytest.approx(37.905, abs=1e-6)
    assert m["torso_tilt_max_deg"] == pytest.approx(39.9, abs=1e-6)
    data = {"dances": 1, "torso_tilt_median_max_deg": 17.0, "body_speed_median_m_s": 0.0, "pose_spread_median_m": 0.0}
    result = long_dance.robust_passes(m, data)
    assert result["tilt_median"] and not result["tilt_p95"]  # 19.95 <= 17 + 3, but 37.9 > 20
    assert not long_dance.robust_passes(m, dict(data, torso_tilt_median_max_deg=16.9))["tilt_median"]


def test_floor_drift_counts_sinking_and_floating_alike():
    """The lowest joint 0.5 m below the seed's floor for a while, or 0.4 m above it (a figure
    floating up): the drift is the larger distance either way; sink_below_floor_m sees only
    the first."""
    floating = standing(40 + 100)
    floating[90:, :, 1] += np.linspace(0.0, 0.4, 50)[:, None]
    m = long_dance.long_dance_measures(floating, [])
    assert m["floor_drift_m"] == pytest.approx(0.4)
    assert m["sink_below_floor_m"] == 0.0
    sinking = floating.copy()
    sinking[60:70, :, 1] -= 0.5
    assert long_dance.floor_drift(sinking, 40) == pytest.approx(0.5)
    assert long_dance.long_dance_measures(sinking, [])["sink_below_floor_m"] == pytest.approx(0.5)
    assert long_dance.floor_drift(standing(60), 40) == 0.0
    # the seed's floor is its own lowest joint over the seed, wherever that is
    raised = standing(40 + 20, height=2.0)
    assert long_dance.floor_drift(raised, 40) == 0.0
    off = {"travel_max_m": 0.0, "floor_drift_m": m["floor_drift_m"]}
    assert not long_dance.robust_passes(m, all_off=off)["all_off_floor"]
    assert long_dance.robust_passes(m, all_off={"travel_max_m": 0.0, "floor_drift_m": 0.29})["all_off_floor"]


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


def test_a_second_beat_detector_is_scored_beside_the_first_with_both_tempi():
    """The protocol's beats on the dance's speed minima (every 10 frames: 120 BPM) and a second
    detector's beats half a period off at the same tempo: the second scores low, both tempi
    are 120 and agree; a second track at 150 BPM (every 8 frames) does not agree, and its
    target is then not applicable."""
    period = 10
    joints = pulsing(40 + 800, period=period)
    beats = np.arange(0, len(joints), period)
    m = long_dance.long_dance_measures(joints, beats, second_beats=beats + period // 2)
    assert m["beat_align"] > 0.95 and m["librosa_beat_align"] < 0.05
    assert m["librosa_beat_align_shifted"] > m["librosa_beat_align"]
    assert m["beat_tempo_mean_bpm"] == pytest.approx(120.0) and m["librosa_tempo_mean_bpm"] == pytest.approx(120.0)
    assert m["tempi_agree"] is True and m["librosa_music_beats"] == 80
    result = long_dance.robust_passes(m)
    assert result["beat_align"] and result["beat_align_librosa"] is False
    same = long_dance.long_dance_measures(joints, beats, second_beats=beats)
    assert same["librosa_beat_align"] == same["beat_align"]
    assert same["librosa_beat_align_shifted"] == same["beat_align_shifted"]
    assert long_dance.robust_passes(same)["beat_align_librosa"] is True
    faster = long_dance.long_dance_measures(joints, beats, second_beats=np.arange(0, len(joints), 8))
    assert faster["librosa_tempo_mean_bpm"] == pytest.approx(150.0) and faster["tempi_agree"] is False
    assert long_dance.robust_passes(faster)["beat_align_librosa"] is None
    none = long_dance.long_dance_measures(joints, beats)
    assert none["librosa_beat_align"] is None and none["tempi_agree"] is None


def test_tempi_agree_within_five_percent_of_the_protocols():
    assert long_dance.tempi_agree(100.0, 104.9) and long_dance.tempi_agree(100.0, 95.0)
    assert not long_dance.tempi_agree(100.0, 105.5) and not long_dance.tempi_agree(137.0, 106.0)
    assert long_dance.tempi_agree(None, 100.0) is None
    # the mean period over the whole track resolves a tempo between whole-frame periods
    beats = np.round(np.arange(200) * 20 * 60 / 137).astype(int)  # 137 BPM at 20 fps
    assert long_dance.mean_tempo_bpm(beats) == pytest.approx(137.0, rel=1e-3)
    assert abs(long_dance.tempo_bpm(beats) - 137.0) > 3  # the median period is 9 frames: 133 BPM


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


def test_script_runs_the_demo_twice_and_prints_both_beside_the_data(tiny_checkpoint, aist_cache, tmp_path, capsys):
    """With --ground --upright 5 over the tiny model's defaults, and again with every correction
    off: two different dances, the first on the seed's floor; the style's data numbers from the
    reference cache beside them, stored as data_measures.json and read back from beside a model."""
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
    import long_dance as script

    from rd_jax.bundled import MUSIC_DIR
    out = tmp_path / "report.json"
    stored = tmp_path / "model" / long_dance.DATA_MEASURES_FILE
    stored.parent.mkdir()
    assert script.main(["--model", str(tiny_checkpoint), "--music", str(MUSIC_DIR / "loop_tabla.flac"),
                        "--seconds", "4", "--out", str(tmp_path / "dances"), "--json", str(out),
                        "--ground", "--upright", "5", "--reference-cache", str(aist_cache),
                        "--write-data-measures", str(stored)]) == 0
    report = json.loads(out.read_text())
    (song,) = report["songs"]
    joints = np.load(song["files"]["joints"])
    off_joints = np.load(song["all_off"]["files"]["joints"])
    assert joints.shape == off_joints.shape == (80, 24, 3)
    assert pathlib.Path(song["all_off"]["files"]["joints"]).parent == tmp_path / "dances" / script.ALL_OFF_FOLDER
    assert not np.allclose(joints, off_joints)
    assert report["all_off_rollout"] == script.ALL_OFF and report["rollout_flags"] == {"ground": True, "upright": 5.0}
    measures, off = song["measures"], song["all_off"]["measures"]
    assert measures["seconds"] == 4.0 and measures["floor_drift_m"] < 1e-4  # the floor holds it
    assert set(song["passes"]) == {"window_speed", "travel", "torso_tilt", "pelvis_height", "beat_align", "all"}
    assert song["data"] == report["data_measures"]["styles"][song["style"]]
    assert song["data"]["dances"] > 0
    assert song["targets"] == long_dance.robust_passes(measures, song["data"], off)
    assert measures["librosa_music_beats"] is not None and measures["librosa_tempo_mean_bpm"] is not None
    printed = capsys.readouterr().out
    assert f"style data numbers of {aist_cache} -> {stored}" in printed
    assert f"loop_tabla.flac ({song['style']}, 4 s)" in printed and f"data {song['style']}" in printed
    assert f"{measures['torso_tilt_median_deg']:.1f}" in printed and f"{off['torso_tilt_median_deg']:.1f}" in printed
    assert "librosa BeatAlign" in printed
    # the stored numbers are the reference cache's, and a model holding them gives them without a cache
    assert long_dance.read_data_measures(stored)["styles"] == report["data_measures"]["styles"]
    import argparse
    args = argparse.Namespace(model=stored.parent, reference_cache=None, reference_splits=None)
    assert script.reference_data(args, None)["styles"] == report["data_measures"]["styles"]
    assert script.reference_data(argparse.Namespace(model=tmp_path, reference_cache=None, reference_splits=None),
                                 None) is None


def data_record(name, split, rotations, too_short=False):
    """A cache SequenceRecord of (T, 24, 3, 3) rotations at the origin, filed under the genre of
    its AIST++-style name."""
    from rd_jax.data import aist
    from rd_jax.data.cache import SequenceRecord

    genre = aist.parse_sequence_name(name).genre
    frames = np.asarray(motion.pack_frames(np.zeros((len(rotations), 3)), rotations, np.zeros((len(rotations), 2))),
                        np.float32)
    return SequenceRecord(name, split, genre, aist.genre_index(genre), aist.parse_sequence_name(name).music_id,
                          frames, np.zeros(len(frames), bool), np.zeros(len(frames), np.int32), too_short)


def rest_with_root(turns) -> np.ndarray:
    """(T, 24, 3, 3) rotations: the global orientation of each frame `turns[t]`, the rest elsewhere."""
    rotations = np.tile(np.eye(3), (len(turns), 24, 1, 1))
    rotations[:, 0] = turns
    return rotations


def tilt_of(turn) -> float:
    """Degrees from vertical of the rest pose's pelvis-to-neck line turned by `turn`."""
    torso = turn @ (REST[12] - REST[0])
    return float(np.degrees(np.arccos(torso[1] / np.linalg.norm(torso))))


def test_style_data_measures_of_a_hand_made_cache():
    """BR: one dance standing still pitched 10 deg (its tilt is the rest torso turned so:
    no speed, no spread) and one spinning in place once per 4 s (every joint circles the pelvis
    at its horizontal distance r: speed 2 r sin(dtheta / 2) per frame, its x and z spreading
    r / sqrt(2) each over a turn); HO: a val dance and a too-short one; PO only in the test split."""
    from rd_jax.data.cache import Dataset

    frames = 200
    pitch = skeleton.axis_angle_to_matrix(np.array([np.radians(-10.0), 0.0, 0.0]))
    step = 2 * np.pi / 80
    spin = np.stack([skeleton.axis_angle_to_matrix(np.array([0.0, step * t, 0.0])) for t in range(frames)])
    still = rest_with_root(np.repeat(pitch[None], frames, axis=0))
    dataset = Dataset([data_record("gBR_sFM_cAll_d01_mBR1_ch01", "train", still),
                       data_record("gBR_sFM_cAll_d01_mBR1_ch02", "train", rest_with_root(spin)),
                       data_record("gHO_sFM_cAll_d01_mHO1_ch01", "val", still),
                       data_record("gHO_sFM_cAll_d01_mHO1_ch02", "train", rest_with_root(spin[:30]), too_short=True),
                       data_record("gPO_sFM_cAll_d01_mPO1_ch01", "test", rest_with_root(spin))], {}, {}, {})
    radius = np.linalg.norm((REST - REST[0])[:, [0, 2]], axis=1)  # (24,) each joint's circle
    speed = 2 * np.sin(step / 2) * radius.mean() * FPS
    spread = np.mean(2 * radius / np.sqrt(2) / 3)  # x and z spread r / sqrt(2), y none: mean over axes
    result = long_dance.style_data_measures(dataset)
    assert list(result) == ["BR", "HO", "PO"]
    assert result["BR"]["dances"] == 2 and result["HO"]["dances"] == 1
    assert result["BR"]["torso_tilt_median_max_deg"] == pytest.approx(tilt_of(pitch), abs=1e-4)
    assert tilt_of(pitch) > tilt_of(np.eye(3)) + 5  # the spinning dance's tilt is the rest pose's
    assert result["BR"]["body_speed_median_m_s"] == pytest.approx(speed / 2, rel=1e-4)  # median of (0, speed)
    assert result["BR"]["pose_spread_median_m"] == pytest.approx(spread / 2, rel=1e-4)
    assert result["PO"]["body_speed_median_m_s"] == pytest.approx(speed, rel=1e-4)
    assert result["PO"]["pose_spread_median_m"] == pytest.approx(spread, rel=1e-4)
    assert result["HO"]["body_speed_median_m_s"] == pytest.approx(0.0, abs=1e-5)
    # a still body's coherence is 0, a steady spin's the cosine of the turn between frames
    assert result["BR"]["velocity_coherence_median"] == pytest.approx(np.cos(step) / 2, rel=1e-3)
    assert result["PO"]["velocity_coherence_median"] == pytest.approx(np.cos(step), rel=1e-3)
    train = long_dance.style_data_measures(dataset, splits=["train"])
    assert list(train) == ["BR"]  # HO's train dance is too short, its other one and PO's are not train


def test_data_measures_of_a_cache_round_trip_through_their_json(aist_cache, tmp_path):
    payload = long_dance.cache_data_measures(aist_cache)
    from rd_jax.data.cache import load_cache
    dataset = load_cache(aist_cache)
    genres = {r.genre for r in dataset.sequences if not r.too_short}
    assert set(payload["styles"]) == genres and payload["splits"] is None
    dances = sum(entry["dances"] for entry in payload["styles"].values())
    assert dances == sum(not r.too_short for r in dataset.sequences)
    for entry in payload["styles"].values():
        assert entry["torso_tilt_median_max_deg"] >= 0 and entry["body_speed_median_m_s"] > 0
        assert entry["pose_spread_median_m"] > 0
    path = long_dance.write_data_measures(tmp_path / long_dance.DATA_MEASURES_FILE, payload)
    assert long_dance.read_data_measures(path) == json.loads(json.dumps(payload))
    train = long_dance.cache_data_measures(aist_cache, ["train"])
    assert train["splits"] == ["train"]
    assert sum(e["dances"] for e in train["styles"].values()) < sum(e["dances"] for e in payload["styles"].values())
    from rd_jax.errors import DataError
    with pytest.raises(DataError, match="not found"):
        long_dance.read_data_measures(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text(json.dumps({"version": 1, "styles": {"BR": {"dances": 3}}}))
    with pytest.raises(DataError, match="not a data measures file"):
        long_dance.read_data_measures(tmp_path / "bad.json")


BR_DATA = {"dances": 8, "torso_tilt_median_max_deg": 5.8, "body_speed_median_m_s": 0.47, "pose_spread_median_m": 0.081,
           "velocity_coherence_median": 0.91}


def healthy_measures(**changes) -> dict:
    """Hand-made measures meeting every ROBUST_TARGETS bar against BR_DATA, with `changes`."""
    m = {"torso_tilt_median_deg": 8.0, "torso_tilt_p95_deg": 15.0, "window_speed_min_m_s": 0.30,
         "window_speed_min_ratio": 0.8, "pose_spread_median_m": 0.07, "travel_max_m": 2.0,
         "pelvis_height_p5_m": 0.75, "floor_drift_m": 0.0, "beat_align": 0.30, "beat_align_shifted": 0.20,
         "librosa_beat_align": 0.25, "librosa_beat_align_shifted": 0.20, "tempi_agree": True}
    return {**m, **changes}


ALL_OFF_OK = {"travel_max_m": 9.0, "floor_drift_m": 0.2}


def test_robust_targets_on_hand_made_measures():
    keys = {"tilt_median", "tilt_p95", "window_speed_data", "window_speed_ratio", "pose_spread", "travel",
            "pelvis_height", "beat_align", "beat_align_librosa", "all_off_travel", "all_off_floor", "all"}
    assert long_dance.robust_passes(healthy_measures(), BR_DATA, ALL_OFF_OK) == {key: True for key in keys}
    # each bar, just past it (the style's: tilt 5.8 + 3, speed 0.6 x 0.47, spread 0.8 x 0.081)
    for target, changes in [("tilt_median", {"torso_tilt_median_deg": 8.9}), ("tilt_p95", {"torso_tilt_p95_deg": 20.1}),
                            ("window_speed_data", {"window_speed_min_m_s": 0.28}),
                            ("window_speed_ratio", {"window_speed_min_ratio": 0.69}),
                            ("pose_spread", {"pose_spread_median_m": 0.064}), ("travel", {"travel_max_m": 3.1}),
                            ("pelvis_height", {"pelvis_height_p5_m": 0.69}), ("beat_align", {"beat_align": 0.249}),
                            ("beat_align_librosa", {"librosa_beat_align": 0.229})]:
        result = long_dance.robust_passes(healthy_measures(**changes), BR_DATA, ALL_OFF_OK)
        assert [key for key, ok in result.items() if not ok] == [target, "all"], target
    assert long_dance.robust_passes(healthy_measures(torso_tilt_median_deg=8.8, window_speed_min_m_s=0.283,
                                                     pose_spread_median_m=0.0649), BR_DATA, ALL_OFF_OK)["all"]
    for key, value in [("travel_max_m", 10.5), ("floor_drift_m", 0.31)]:
        result = long_dance.robust_passes(healthy_measures(), BR_DATA, dict(ALL_OFF_OK, **{key: value}))
        failed = f"all_off_{'travel' if 'travel' in key else 'floor'}"
        assert [k for k, ok in result.items() if not ok] == [failed, "all"]
    # disagreeing tempi: the librosa target does not apply, and the rest can still all hold
    result = long_dance.robust_passes(healthy_measures(tempi_agree=False, librosa_beat_align=0.0), BR_DATA, ALL_OFF_OK)
    assert result["beat_align_librosa"] is None and result["all"] is True
    # without the style's data or the all-off dance those targets are unchecked, and so is "all"
    result = long_dance.robust_passes(healthy_measures())
    assert {k for k, ok in result.items() if ok is None} == {"tilt_median", "window_speed_data", "pose_spread",
                                                             "all_off_travel", "all_off_floor", "all"}
    assert long_dance.robust_passes(healthy_measures(travel_max_m=4.0))["all"] is False
    assert long_dance.robust_thresholds(BR_DATA) == pytest.approx(
        {"tilt_median_max_deg": 8.8, "window_speed_min_m_s": 0.282, "pose_spread_min_m": 0.0648})


def test_side_by_side_table_marks_each_target():
    defaults = healthy_measures(window_s=20.0, beat_tempo_mean_bpm=137.0, librosa_tempo_mean_bpm=106.0,
                                tempi_agree=False, velocity_coherence=-0.35)
    off = healthy_measures(window_s=20.0, travel_max_m=93.0, floor_drift_m=3.9, torso_tilt_median_deg=31.0)
    result = long_dance.robust_passes(defaults, BR_DATA, off)
    table = long_dance.format_side_by_side("song.wav (BR)", defaults, off, "BR", BR_DATA, result)
    lines = table.splitlines()
    assert lines[0] == "song.wav (BR)" and "data BR" in lines[1]
    row = {line.split("  ")[1]: line for line in lines[2:-1] if line.startswith("  ") and not line.startswith("  (")}
    assert "8.0 ok" in row["tilt median (deg)"] and "31.0" in row["tilt median (deg)"]
    assert "5.8" in row["tilt median (deg)"] and "= 8.8" in row["tilt median (deg)"]
    assert "93.0 FAIL" in row["travel max (m)"] and "2.0 ok" in row["travel max (m)"]
    assert "3.90 FAIL" in row["floor drift (m)"]
    assert "0.081" in row["pose spread (m)"] and "= 0.065" in row["pose spread (m)"]
    assert "137/106" in row["tempo protocol/librosa"]
    assert "-0.35" in row["velocity coherence"] and "0.91" in row["velocity coherence"] and "FAIL" not in row["velocity coherence"]
    assert "fails all_off_travel, all_off_floor" in table
    assert "tempi differ by more than 5%" in table
    no_data = long_dance.format_side_by_side("x", defaults, None, "BR", None, long_dance.robust_passes(defaults))
    assert "not checked: tilt_median" in no_data and "8.0 n/a" in no_data and "no data numbers for style BR" in no_data
