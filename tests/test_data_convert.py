"""Format conversion between AIST++ .pkl, 219-D .npy and FK joints .npy."""

import chex
import numpy as np
import pytest

from rd_jax import cli, motion, skeleton
from rd_jax.data import aist
from rd_jax.data.aist import DataError
from rd_jax.export.convert import convert

@pytest.fixture
def golden_pkl(golden, tmp_path):
    """Golden sequence 3 written as an AIST++ file (scaling 93, 60 fps, no fps entry)."""
    path = tmp_path / f"{golden['names'][3]}.pkl"
    aist.write_motion_pkl(path, golden["smpl_poses"][3], golden["smpl_trans"][3], smpl_scaling=93.0)
    return path


def test_pkl_to_joints_equals_golden_fk(golden, golden_pkl, tmp_path):
    out60 = tmp_path / "a60.joints.npy"
    assert cli.main(["convert", str(golden_pkl), str(out60), "--fps", "60"]) == 0
    joints = np.load(out60)
    chex.assert_shape(joints, (240, 24, 3))
    chex.assert_type(joints, np.float32)
    np.testing.assert_allclose(joints, golden["joints"][3], atol=1e-5)
    convert(golden_pkl, tmp_path / "a20.joints.npy", "joints")
    np.testing.assert_allclose(np.load(tmp_path / "a20.joints.npy"), golden["joints"][3][::3], atol=1e-5)


def test_pkl_npy_pkl_round_trip(golden, golden_pkl, tmp_path):
    convert(golden_pkl, tmp_path / "frames.npy", "npy")
    frames = np.load(tmp_path / "frames.npy")
    chex.assert_shape(frames, (80, motion.POSE_DIM))
    np.testing.assert_allclose(frames, aist.motion_pkl_to_frames(golden_pkl), atol=1e-6)
    assert cli.main(["convert", str(tmp_path / "frames.npy"), str(tmp_path / "back.dat"), "--to", "pkl"]) == 0
    record = aist.load_motion_pkl(tmp_path / "back.dat")
    assert record["fps"] == 20 and float(record["smpl_scaling"][0]) == 1.0
    chex.assert_shape([record["smpl_poses"], record["smpl_trans"]], [(80, 72), (80, 3)])
    np.testing.assert_allclose(record["smpl_trans"], golden["smpl_trans"][3][::3], atol=1e-5)
    # axis-angle may differ by 2 pi wraps; the rotations must agree
    np.testing.assert_allclose(
        skeleton.axis_angle_to_matrix(record["smpl_poses"].reshape(-1, 24, 3)),
        skeleton.axis_angle_to_matrix(golden["smpl_poses"][3][::3].reshape(-1, 24, 3)), atol=1e-5)
    # a 20 fps pkl is not decimated again
    np.testing.assert_allclose(aist.motion_pkl_to_frames(tmp_path / "back.dat"), frames, atol=1e-5)
    convert(tmp_path / "back.dat", tmp_path / "back.joints.npy", "joints")
    np.testing.assert_allclose(np.load(tmp_path / "back.joints.npy"), golden["joints"][3][::3], atol=1e-5)


def test_npy_with_contacts_and_to_joints(tmp_path):
    rng = np.random.default_rng(0)
    rotations = skeleton.axis_angle_to_matrix(rng.normal(size=(12, 24, 3)))
    frames = motion.pack_frames(rng.normal(size=(12, 3)), rotations, np.ones((12, 2))).astype(np.float32)
    np.save(tmp_path / "f.npy", frames)
    convert(tmp_path / "f.npy", tmp_path / "g.npy", "npy")
    np.testing.assert_array_equal(np.load(tmp_path / "g.npy"), frames[:, :219])
    convert(tmp_path / "f.npy", tmp_path / "f.joints.npy", "joints")
    np.testing.assert_allclose(np.load(tmp_path / "f.joints.npy"), motion.frames_to_joints(frames), atol=1e-5)


def test_impossible_and_bad_conversions_fail_clearly(golden, golden_pkl, tmp_path, capsys):
    np.save(tmp_path / "j.joints.npy", golden["joints"][0])
    assert cli.main(["convert", str(tmp_path / "j.joints.npy"), str(tmp_path / "x.pkl")]) == 2
    assert "j.joints.npy: joint positions cannot be converted to pkl" in capsys.readouterr().err
    assert not (tmp_path / "x.pkl").exists()
    bad = np.zeros((5, 219), np.float32)
    bad[2, 9] = np.nan
    np.save(tmp_path / "nan.npy", bad)
    np.save(tmp_path / "shape.npy", np.zeros((5, 100), np.float32))
    (tmp_path / "junk.npy").write_bytes(b"nope")
    cases = [
        (tmp_path / "nan.npy", tmp_path / "o.pkl", "pkl", 20, "nan.npy: values must be finite"),
        (tmp_path / "shape.npy", tmp_path / "o.pkl", "pkl", 20, r"shape.npy: .*\(5, 100\)"),
        (tmp_path / "junk.npy", tmp_path / "o.pkl", "pkl", 20, "junk.npy: unreadable"),
        (tmp_path / "missing.npy", tmp_path / "o.pkl", "pkl", 20, "missing.npy: file not found"),
        (golden_pkl, tmp_path / "o.joints.npy", "joints", 7, "--fps 7 does not divide"),
        (golden_pkl, tmp_path / "o.npy", "npy", 60, "o.npy: our .npy frames are 20 fps"),
    ]
    for source, target, kind, fps, message in cases:
        with pytest.raises(DataError, match=message):
            convert(source, target, kind, fps=fps)
        assert not target.exists()
    assert cli.main(["convert", str(golden_pkl), str(tmp_path / "out.txt")]) == 2
    assert "out.txt: cannot tell the output format" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*.tmp"))


def test_an_existing_directory_as_output_gets_the_input_name_in_it(golden_pkl, tmp_path, capsys):
    """As cp does: `convert x.pkl DIR --to npy` writes DIR/x.npy (the joints suffix for joints)."""
    folder = tmp_path / "converted"
    folder.mkdir()
    for target, name, rate in (("npy", f"{golden_pkl.stem}.npy", ""),
                               ("joints", f"{golden_pkl.stem}.joints.npy", f", 20 fps in {golden_pkl.stem}.joints.json")):
        assert cli.main(["convert", str(golden_pkl), str(folder), "--to", target]) == 0
        assert capsys.readouterr().out == f"wrote {folder / name} ({target}{rate})\n"
    np.testing.assert_allclose(np.load(folder / f"{golden_pkl.stem}.npy"), aist.motion_pkl_to_frames(golden_pkl),
                               atol=1e-6)
    assert sorted(path.name for path in folder.iterdir()) == sorted(
        [f"{golden_pkl.stem}.npy", f"{golden_pkl.stem}.joints.npy", f"{golden_pkl.stem}.joints.json"])


@pytest.mark.parametrize("case, message", [
    ("directory_without_to", "converted: is a directory; pass --to pkl|npy|joints"),
    ("under_a_file", "x.npy: {tmp}/a_file is not a directory"),
    ("the_input_itself", "{pkl}: is the input file; give another output"),
    ("input_name_is_a_directory", "converted/{stem}.npy: is a directory; give a file name"),
])
def test_an_output_that_cannot_be_the_file_is_one_error_line(golden_pkl, tmp_path, capsys, case, message):
    folder = tmp_path / "converted"
    folder.mkdir()
    (tmp_path / "a_file").write_text("not a folder")
    output, extra = {"directory_without_to": (folder, []), "under_a_file": (tmp_path / "a_file" / "x.npy", []),
                     "the_input_itself": (tmp_path, ["--to", "pkl"]),
                     "input_name_is_a_directory": (folder, ["--to", "npy"])}[case]
    if case == "input_name_is_a_directory":
        (folder / f"{golden_pkl.stem}.npy").mkdir()
    before = sorted(tmp_path.rglob("*"))
    assert cli.main(["convert", str(golden_pkl), str(output), *extra]) == 2
    err = capsys.readouterr().err
    expected = message.format(tmp=tmp_path, pkl=golden_pkl, stem=golden_pkl.stem)
    assert err.count("\n") == 1 and err.startswith("error: ") and expected in err, err
    assert sorted(tmp_path.rglob("*")) == before  # nothing written, the input untouched
