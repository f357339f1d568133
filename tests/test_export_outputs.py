"""write_outputs, the AIST++ pkl writer and the foot lock."""
import chex
import numpy as np
import pytest
from export_helpers import random_frames

from rd_jax import motion, skeleton
from rd_jax.data import aist
from rd_jax.export import FORMATS, ExportError, foot_lock, read_bvh, write_aist_pkl, write_outputs


def test_pkl_round_trips_through_the_aist_reader(tmp_path):
    frames = random_frames(np.random.default_rng(0), 25)
    path = write_aist_pkl(tmp_path / "dance.pkl", frames, fps=20)
    record = aist.load_motion_pkl(path)
    assert record["fps"] == 20
    np.testing.assert_array_equal(record["smpl_scaling"], [1.0])
    chex.assert_shape([record["smpl_poses"], record["smpl_trans"]], [(25, 72), (25, 3)])
    root, rotations, _ = motion.unpack_frames(frames)
    np.testing.assert_allclose(record["smpl_trans"], root, atol=1e-6)
    np.testing.assert_allclose(skeleton.axis_angle_to_matrix(record["smpl_poses"].reshape(25, 24, 3)),
                               rotations, atol=1e-5)
    back = aist.motion_pkl_to_frames(path)  # fps 20: no decimation
    chex.assert_shape(back, (25, 219))
    np.testing.assert_allclose(back, frames, atol=1e-5)


def test_pkl_needs_an_integer_fps(tmp_path):
    with pytest.raises(ExportError, match="integer fps"):
        write_aist_pkl(tmp_path / "d.pkl", random_frames(np.random.default_rng(0), 3), fps=29.97)


def test_every_format_describes_the_same_motion(tmp_path):
    frames = random_frames(np.random.default_rng(1), 12, contacts=True)
    paths = write_outputs(frames, tmp_path / "out" / "dance", music_path=None, title="t", progress=False)
    assert set(paths) == set(FORMATS) | {"joints_sidecar"}
    assert {p.name for p in paths.values()} == {"dance.pkl", "dance.npy", "dance_joints.npy", "dance_joints.json",
                                                "dance.bvh", "dance.mp4"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in paths.values())
    pose = np.load(paths["npy"])
    chex.assert_shape(pose, (12, 219))
    chex.assert_type(pose, np.float32)
    np.testing.assert_allclose(pose, frames[:, :219], atol=1e-5)
    joints = np.load(paths["joints"])
    chex.assert_shape(joints, (12, 24, 3))
    np.testing.assert_allclose(joints, motion.frames_to_joints(frames.astype(np.float64)), atol=1e-5)
    np.testing.assert_allclose(read_bvh(paths["bvh"])[0], pose, atol=1e-5)
    np.testing.assert_allclose(aist.motion_pkl_to_frames(paths["pkl"]), pose, atol=1e-5)
    assert paths["mp4"].stat().st_size > 1000


def test_a_failing_mp4_leaves_the_other_formats_complete(tmp_path):
    """The other formats are written beside the mp4 (by a second thread): when its encoder
    fails on music it cannot decode, they are still complete and the same as written alone,
    and no mp4 is left."""
    frames = random_frames(np.random.default_rng(4), 30, contacts=True)
    bogus = tmp_path / "bogus.wav"
    bogus.write_bytes(b"not audio at all" * 10)
    with pytest.raises(ExportError, match="ffmpeg failed.*bogus.wav"):
        write_outputs(frames, tmp_path / "with" / "dance", music_path=bogus, progress=False)
    alone = write_outputs(frames, tmp_path / "alone" / "dance", formats=[f for f in FORMATS if f != "mp4"],
                          progress=False)
    written = sorted(p.name for p in (tmp_path / "with").iterdir())
    assert written == sorted(p.name for p in alone.values())
    for path in alone.values():
        assert (tmp_path / "with" / path.name).read_bytes() == path.read_bytes(), path.name


def test_predicted_rotations_are_projected_once_for_all_formats(tmp_path):
    """Slightly non-orthonormal blocks (as a network predicts them) give rigid, consistent files."""
    frames = random_frames(np.random.default_rng(2), 6).astype(np.float64)
    noisy = frames + np.concatenate([np.zeros((6, 3)), 0.02 * np.random.default_rng(3).normal(size=(6, 216))], 1)
    paths = write_outputs(noisy, tmp_path / "d", formats={"npy", "joints", "bvh"}, progress=False)
    _, rotations, _ = motion.unpack_frames(np.load(paths["npy"]).astype(np.float64))
    np.testing.assert_allclose(rotations @ np.swapaxes(rotations, -1, -2), np.broadcast_to(np.eye(3), rotations.shape),
                               atol=1e-5)
    np.testing.assert_allclose(rotations, skeleton.orthonormalize(motion.unpack_frames(noisy)[1]), atol=1e-6)
    np.testing.assert_allclose(np.load(paths["joints"]), motion.frames_to_joints(np.load(paths["npy"])), atol=1e-5)
    np.testing.assert_allclose(read_bvh(paths["bvh"])[0], np.load(paths["npy"]), atol=1e-5)


@pytest.mark.parametrize("bad, kwargs, message", [
    (np.zeros((5, 100)), {}, r"shape \(T, 219\) or \(T, 221\)"),
    (np.zeros((0, 219)), {}, "no frames"),
    ("nan", {}, r"NaN or infinity in 1 frame \(first at frame 3\)"),
    (None, {"formats": {"npy", "gif"}}, "unknown output format"),
    (None, {"fps": 0}, "fps must be positive"),
    (None, {"music_path": "/nonexistent/song.wav"}, "song.wav: music file not found"),
    (None, {"lock_feet": True}, "foot lock needs"),
])
def test_bad_input_raises_before_anything_is_written(tmp_path, bad, kwargs, message):
    frames = random_frames(np.random.default_rng(4), 5)
    if isinstance(bad, str):
        frames[3, 100] = np.nan
    elif bad is not None:
        frames = bad
    with pytest.raises(ExportError, match=message):
        write_outputs(frames, tmp_path / "dance", progress=False, **kwargs)
    assert list(tmp_path.iterdir()) == []


# --- foot lock -------------------------------------------------------------------------------

def sliding_dance(num_frames=30, seed=5):
    """(T, 221) float64: a gently moving body whose root slides along x and z."""
    rng = np.random.default_rng(seed)
    phase = np.linspace(0, 2 * np.pi, num_frames)[:, None, None]
    aa = 0.3 * np.sin(phase + rng.uniform(0, 2 * np.pi, size=(1, 24, 3)))
    root = np.stack([np.linspace(0, 1.5, num_frames), 0.05 * np.sin(phase[:, 0, 0]),
                     np.linspace(0, -0.8, num_frames)], -1)
    return motion.pack_frames(root, skeleton.axis_angle_to_matrix(aa), np.zeros((num_frames, 2)))


def ankles_xz(frames):
    return motion.frames_to_joints(frames)[:, [7, 8]][..., [0, 2]]  # (T, left/right, x/z)


def test_a_planted_foot_stops_sliding():
    frames = sliding_dance()
    frames[5:16, 219] = 0.9  # left contact
    frames[18:26, 220] = 0.8  # right contact
    locked = foot_lock(frames)
    chex.assert_shape(locked, frames.shape)
    chex.assert_type(locked, frames.dtype)
    before, after = ankles_xz(frames), ankles_xz(locked)
    assert np.ptp(before[5:16, 0], axis=0).max() > 0.3  # it did slide
    np.testing.assert_allclose(after[5:16, 0], np.broadcast_to(after[5, 0], (11, 2)), atol=1e-9)
    np.testing.assert_allclose(after[18:26, 1], np.broadcast_to(after[18, 1], (8, 2)), atol=1e-9)
    # only the horizontal root changes, and it never jumps: each step moves at most as far as
    # the planted ankle moved in the original
    np.testing.assert_array_equal(locked[:, 1], frames[:, 1])
    np.testing.assert_array_equal(locked[:, 3:], frames[:, 3:])
    shift = (locked - frames)[:, [0, 2]]
    np.testing.assert_array_equal(shift[:6], 0.0)  # nothing before the first planted step
    step = np.linalg.norm(np.diff(shift, axis=0), axis=-1)
    assert step.max() <= np.linalg.norm(np.diff(before, axis=0), axis=-1).max() + 1e-12
    np.testing.assert_allclose(shift[16:19], np.broadcast_to(shift[15], (3, 2)))  # held between spans


def test_both_feet_planted_share_the_correction():
    frames = sliding_dance()
    frames[:, 219:] = 1.0
    locked = foot_lock(frames)
    before, after = ankles_xz(frames), ankles_xz(locked)
    # the mean of the two ankles is held exactly; each keeps half of the feet's relative motion
    np.testing.assert_allclose(after.mean(axis=1), np.broadcast_to(after[0].mean(axis=0), (30, 2)), atol=1e-9)
    relative = (before[:, 0] - before[:, 1]) - (before[0, 0] - before[0, 1])
    np.testing.assert_allclose(after[:, 0] - after[0, 0], relative / 2, atol=1e-9)


def test_contacts_below_threshold_change_nothing():
    frames = sliding_dance()
    frames[:, 219:] = 0.4
    np.testing.assert_array_equal(foot_lock(frames), frames)
    assert not np.array_equal(foot_lock(frames, threshold=0.3), frames)


def test_foot_lock_keeps_float32_and_needs_contacts():
    frames = sliding_dance().astype(np.float32)
    frames[3:9, 219] = 1.0
    chex.assert_type(foot_lock(frames), np.float32)
    with pytest.raises(ExportError, match="contact channels"):
        foot_lock(frames[:, :219])


def test_write_outputs_applies_the_foot_lock_on_request(tmp_path):
    frames = sliding_dance()
    frames[4:20, 220] = 1.0
    plain = np.load(write_outputs(frames, tmp_path / "plain", formats={"joints"})["joints"])
    locked = np.load(write_outputs(frames, tmp_path / "locked", formats={"joints"}, lock_feet=True)["joints"])
    assert np.ptp(plain[4:20, 8][:, [0, 2]], axis=0).max() > 0.3
    assert np.ptp(locked[4:20, 8][:, [0, 2]], axis=0).max() < 1e-5
