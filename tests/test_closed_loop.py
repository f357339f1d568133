"""experiments/closed_loop.py: the closed-loop health numbers of a dance, and the script end to end."""
import json
import pathlib
import sys

import numpy as np
import pytest

from rd_jax import motion, skeleton

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
import closed_loop  # noqa: E402


def standing_dance(frames=60):
    """(T, 221) T-pose frames with the root 1 m up, contacts off."""
    dance = np.zeros((frames, motion.FRAME_DIM), np.float32)
    dance[:, motion.ROTATIONS] = np.tile(np.eye(3, dtype=np.float32).ravel(), 24)
    dance[:, 1] = 1.0
    return dance


def rest_torso_tilt(root_rotation):
    """Degrees from vertical of the rest pose's pelvis-to-neck vector turned by root_rotation."""
    rest = skeleton.rest_joint_positions()
    torso = root_rotation @ (rest[closed_loop.NECK] - rest[0])
    return np.degrees(np.arccos(torso[1] / np.linalg.norm(torso)))


def test_health_of_a_known_dance():
    dance = standing_dance()
    seed_floor = motion.frames_to_joints(dance[:1])[0, :, 1].min()
    dance[40:, 0] = np.linspace(0.0, 3.0, 20)   # walks 3 m along x after the seed
    dance[40:, 2] = np.linspace(0.0, 4.0, 20)   # and 4 m along z: 5 m away at the end
    dance[50:, 1] = 0.25                        # then sinks 0.75 m
    bend = skeleton.axis_angle_to_matrix(np.array([0.0, 0.0, 0.5]))
    dance[45, 3 + 9 * 16:3 + 9 * 17] = bend.ravel()  # one elbow bend: the body moves a little
    health = closed_loop.dance_health(dance, 40)
    assert health["travel_m"] == pytest.approx(5.0, abs=1e-5)
    assert (health["root_height_min_m"], health["root_height_max_m"]) == (pytest.approx(0.25), pytest.approx(1.0))
    assert health["sink_below_floor_m"] == pytest.approx(0.75, abs=1e-5)
    assert seed_floor < 0.25  # the feet were above the origin: sinking is measured from the seed's floor
    assert health["seed_body_speed_m_s"] == pytest.approx(0.0, abs=1e-9)
    assert health["body_speed_m_s"] > 0.01
    # the rest pose's pelvis-to-neck line leans slightly: its angle from vertical, every frame
    assert health["torso_tilt_max_deg"] == pytest.approx(rest_torso_tilt(np.eye(3)), abs=1e-4)


def test_torso_tilt_is_the_angle_of_pelvis_to_neck_from_vertical():
    dance = standing_dance()
    expected = []
    for t, angle in zip(range(40, 60), np.linspace(0.0, 0.6, 20)):  # lean sideways up to 0.6 rad
        rotation = skeleton.axis_angle_to_matrix(np.array([0.0, 0.0, angle]))
        dance[t, 3:12] = rotation.ravel()
        expected.append(rest_torso_tilt(rotation))
    health = closed_loop.dance_health(dance, 40)
    assert expected[-1] > 30
    assert health["torso_tilt_max_deg"] == pytest.approx(max(expected), abs=1e-4)
    assert health["torso_tilt_median_deg"] == pytest.approx(np.median(expected), abs=1e-4)


def test_script_reports_every_bundled_clip_and_the_reference_dances(tiny_checkpoint, aist_cache, tmp_path,
                                                                    capsys):
    out = tmp_path / "health.json"
    assert closed_loop.main(["--model", str(tiny_checkpoint), "--step", "latest", "--seconds", "2.5",
                             "--samples", "1", "--reference-cache", str(aist_cache), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert [song["music"] for song in report["songs"]] == ["loop_amen_full.flac", "loop_tabla.flac",
                                                            "loop_safari.flac"]
    for song in report["songs"]:
        (dance,) = song["dances"]
        assert all(np.isfinite(value) for value in dance.values() if isinstance(value, float))
        # the long-dance measures of the dance against its song's beats, with the targets' verdict
        assert len(dance["long_dance"]["window_speed_m_s"]) == 1
        # beat_track beats: a few in 2.5 s (at most 3 a second), not every frame
        assert 0 < dance["long_dance"]["music_beats"] <= 2.5 * 3
        assert dance["long_dance"]["travel_max_m"] == pytest.approx(dance["travel_m"], abs=1e-4)
        assert set(dance["passes"]) >= {"travel", "beat_align", "all"}
    from rd_jax.data.cache import load_cache
    training = [r.name for r in load_cache(aist_cache).sequences if r.split == "train" and len(r.frames) > 41]
    assert sorted(report["reference"]) == sorted(training) and training
    printed = capsys.readouterr().out
    assert printed.count(" travel ") - printed.count(", travel max") == 3 + len(training) and printed.count("long-dance measures") == 3
