"""Every file `generate` / `save` / `convert` writes is read back by `evaluate` (every protocol),
`convert` and `generate --seed-motion` with no extra flag: a joints .npy stores its rate in a
sidecar `NAME.json`; one without (an older or foreign file) is never read at a guessed rate
without a word naming the flag that settles it (issue 30.1)."""
import json

import numpy as np
import pytest

from rd_jax import api, cli, motion, skeleton
from rd_jax.data import aist
from rd_jax.errors import UserError
from rd_jax.export import FORMATS, write_outputs
from rd_jax.export.motion_files import joints_sidecar, read_motion
from rd_jax.evaluation import inputs

SONGS = ("mBR0", "mPO1", "mHO5")


def run(capsys, *args):
    status = cli.main([*map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.fixture(scope="module")
def generated(tiny_checkpoint, aist_tree, tmp_path_factory):
    """`generate` of three songs into one folder, every format but the mp4 (slow to render)."""
    out = tmp_path_factory.mktemp("generated") / "out"
    songs = [aist_tree.music_dir / f"{song}.wav" for song in SONGS]
    formats = ",".join(name for name in FORMATS if name != "mp4")
    assert cli.main(["generate", "--checkpoint", str(tiny_checkpoint), "--music", *map(str, songs),
                     "--seconds", "4", "--out", str(out), "--formats", formats]) == 0
    return out


@pytest.mark.parametrize("protocol", ["fact", "bailando", "robustdancer"])
def test_a_generate_folder_is_scored_under_every_protocol_with_no_flag(
        generated, aist_tree, tmp_path, capsys, protocol):
    """Before: under fact and bailando (60 fps) the 20-fps joint files were read as 60 fps, and
    `evaluate` refused the folder: "... two files of dance mBR0 but hold different motions: 238 vs 80 frames"."""
    capsys.readouterr()
    out = tmp_path / "result.json"
    status, stdout, err = run(capsys, "evaluate", "--pred", generated, "--gt", aist_tree.aist_dir / "motions",
                              "--protocol", protocol, "--seed-frames", 0, "--frames", "all",
                              "--music-dir", aist_tree.music_dir, "--json", out, "--no-cache")
    assert status == 0, err
    assert "Traceback" not in err and "joint file" not in err  # every joints file knows its rate
    result = json.loads(out.read_text())
    assert result["counts"]["generated"] == 3
    unscored = result["inputs"]["generated"]["unscored_files"]
    assert sorted(unscored) == sorted(str(generated / f"{song}{suffix}") for song in SONGS
                                      for suffix in (".pkl", ".bvh", "_joints.npy"))
    # the scored files are the 219-D frames; the same dances read from their joints give the same score
    joints_only = tmp_path / "joints_only"
    joints_only.mkdir()
    for song in SONGS:
        for suffix in ("_joints.npy", "_joints.json"):
            (joints_only / f"{song}{suffix}").write_bytes((generated / f"{song}{suffix}").read_bytes())
    status, _, err = run(capsys, "evaluate", "--pred", joints_only, "--gt", aist_tree.aist_dir / "motions",
                         "--protocol", protocol, "--seed-frames", 0, "--frames", "all",
                         "--music-dir", aist_tree.music_dir, "--json", tmp_path / "joints.json", "--no-cache")
    assert status == 0, err
    from_joints = json.loads((tmp_path / "joints.json").read_text())
    assert from_joints["counts"] == result["counts"]
    fps = result["protocol"]["fps"]
    for song in SONGS:  # the same motion at the protocol's rate (FID of 3 dances amplifies float rounding)
        np.testing.assert_allclose(inputs.load_joints(joints_only / f"{song}_joints.npy", fps),
                                   inputs.load_joints(generated / f"{song}.npy", fps), atol=1e-4)
        if fps == 20:  # (at 60 fps the interpolated frames have equal speeds: their minima are float rounding's)
            assert from_joints["beat_scores"][f"{song}_joints.npy"] == pytest.approx(
                result["beat_scores"][f"{song}.npy"], abs=1e-6)


def test_each_written_file_is_read_back_by_convert_and_as_a_seed(generated, tmp_path, capsys):
    frames = np.load(generated / "mBR0.npy")
    expected_joints = motion.frames_to_joints(frames.astype(np.float64))
    sidecar = json.loads((generated / "mBR0_joints.json").read_text())
    assert sidecar["fps"] == 20 and sidecar["frames"] == len(frames)
    for suffix in (".npy", ".pkl", ".bvh"):
        source = generated / f"mBR0{suffix}"
        # convert reads it (to joints at 20 fps, with their rate stored)
        target = tmp_path / f"from_{suffix[1:]}.joints.npy"
        status, stdout, err = run(capsys, "convert", source, target)
        assert status == 0, err
        np.testing.assert_allclose(np.load(target), expected_joints, atol=2e-3)
        assert read_motion(target).fps == 20.0
        assert json.loads(joints_sidecar(target).read_text())["fps"] == 20
        # and generate's seed loader reads it as the same 20 fps motion
        seed = api.load_seed_motion(source)
        assert seed.shape == (len(frames), motion.FRAME_DIM)
        np.testing.assert_allclose(seed[:, :motion.POSE_DIM], frames, atol=2e-3)
    # joints carry no rotations: a clear refusal, not a misreading
    status, _, err = run(capsys, "convert", generated / "mBR0_joints.npy", tmp_path / "x.pkl")
    assert status == 2 and "joint positions cannot be converted to pkl" in err and len(err.splitlines()) == 1
    with pytest.raises(UserError, match="expected"):
        api.load_seed_motion(generated / "mBR0_joints.npy")


def test_a_converted_60_fps_joints_file_is_read_at_60_fps(aist_tree, tmp_path):
    pkl = aist_tree.motion_path(aist_tree.splits["train"][0])
    target = tmp_path / "dance.joints.npy"
    assert cli.main(["convert", str(pkl), str(target), "--fps", "60"]) == 0
    assert json.loads(joints_sidecar(target).read_text())["fps"] == 60
    smpl = aist.read_smpl_motion(pkl)
    reference = skeleton.forward_kinematics(
        skeleton.axis_angle_to_matrix(smpl.poses.astype(np.float64).reshape(-1, 24, 3)), smpl.translation)
    np.testing.assert_allclose(inputs.load_joints(target, 20), reference[::3], atol=1e-4)
    np.testing.assert_allclose(inputs.load_joints(target, 60), reference, atol=1e-4)


def test_joint_files_without_a_rate_are_read_only_with_a_warning_naming_the_flag(golden, tmp_path, capsys):
    folder, gt = tmp_path / "pred", tmp_path / "gt"
    folder.mkdir()
    gt.mkdir()
    for i, name in enumerate(golden["names"]):
        np.save((gt if golden["is_gt"][i] else folder) / f"{name}.npy", golden["joints"][i][::3])
    common = ["--gt", gt, "--protocol", "fact", "--seed-frames", 0, "--frames", "all", "--no-cache",
              "--gt-joints-fps", 20]
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--json", tmp_path / "guessed.json")
    assert status == 0
    warning = [line for line in err.splitlines() if "store no frame rate" in line]
    assert len(warning) == 1 and warning[0].startswith("warning: 16 generated joint files store no frame rate (e.g. ")
    assert "read at the protocol's 60 fps; pass --joints-fps N to give their rate" in warning[0]
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--joints-fps", 20,
                         "--json", tmp_path / "flag.json")
    assert status == 0 and "store no frame rate" not in err
    # a sidecar says the same as the flag, with no flag and no warning
    for path in folder.glob("*.npy"):
        joints_sidecar(path).write_text(json.dumps({"fps": 20, "frames": len(np.load(path))}))
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--json", tmp_path / "sidecar.json")
    assert status == 0 and "store no frame rate" not in err
    flag, stored, guessed = (json.loads((tmp_path / f"{name}.json").read_text())
                             for name in ("flag", "sidecar", "guessed"))
    assert flag["FID_k"] == stored["FID_k"] != guessed["FID_k"]
    # a flag that contradicts a sidecar, and a sidecar of another file, are refused naming the file
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--joints-fps", 60,
                         "--json", tmp_path / "x.json")
    assert status == 2 and "says 20 fps but --joints-fps 60 was given" in err
    first = sorted(folder.glob("*.npy"))[0]
    joints_sidecar(first).write_text(json.dumps({"fps": 20, "frames": 3}))
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--json", tmp_path / "x.json")
    assert status == 2 and f"error: {joints_sidecar(first)} describes 3 frames but {first.name} holds" in err
    joints_sidecar(first).write_text("{\"fps\": ")
    status, _, err = run(capsys, "evaluate", "--pred", folder, *common, "--json", tmp_path / "x.json")
    assert status == 2 and f"error: {joints_sidecar(first)}: unreadable rate of {first.name}" in err
    assert not (tmp_path / "x.json").exists()


def test_write_outputs_lists_the_sidecar_with_the_files(tmp_path):
    rng = np.random.default_rng(0)
    rotations = skeleton.axis_angle_to_matrix(rng.normal(0, 0.3, (10, 24, 3)))
    frames = motion.pack_frames(rng.normal(0, 0.1, (10, 3)), rotations)
    paths = write_outputs(frames, tmp_path / "d", formats=("joints",), fps=30, progress=False)
    assert sorted(paths) == ["joints", "joints_sidecar"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d_joints.json", "d_joints.npy"]
    assert read_motion(paths["joints"]).fps == 30.0
