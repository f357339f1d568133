"""`python -m rd_jax evaluate` / `evaluate-longterm` end to end on small directories."""
import json
import pathlib

import numpy as np
import pytest
import soundfile

from rd_jax import motion
from rd_jax.cli import main
from rd_jax.data import aist
from rd_jax.evaluation import inputs
from rd_jax.export import write_outputs

DATA = pathlib.Path(__file__).parent / "data"


def music_onehot_20fps(bpm, length):
    beats = np.zeros(length, dtype=np.int8)
    beats[np.clip(np.round(np.arange(0, length / 20, 60 / bpm) * 20).astype(int), 0, length - 1)] = 1
    return beats


@pytest.fixture(scope="module")
def dirs(golden, tmp_path_factory):
    """pred/gt joints at 60 fps and at 20 fps, AIST++ pkls, 219-D frames, music one-hots."""
    root = tmp_path_factory.mktemp("eval")
    layout = {name: root / name for name in
              ("pred60", "gt60", "pred20", "gt20", "pred_pkl", "gt_pkl", "pred219", "music60", "music20")}
    for folder in layout.values():
        folder.mkdir()
    for i, name in enumerate(golden["names"]):
        side = "gt" if golden["is_gt"][i] else "pred"
        joints = golden["joints"][i]
        np.save(layout[f"{side}60"] / f"{name}.npy", joints)
        np.save(layout[f"{side}20"] / f"{name}.npy", joints[::3])
        aist.write_motion_pkl(layout[f"{side}_pkl"] / f"{name}.pkl", golden["smpl_poses"][i],
                              golden["smpl_trans"][i], smpl_scaling=93.0)
        if side == "pred":
            frames = aist.smpl_to_frames(golden["smpl_poses"][i][::3], golden["smpl_trans"][i][::3])
            np.save(layout["pred219"] / f"{name}.npy", frames)
        music_id = aist.parse_sequence_name(name).music_id
        np.save(layout["music60"] / f"{music_id}.npy", golden["music_beats_60fps"][i])
        np.save(layout["music20"] / f"{music_id}.npy", music_onehot_20fps(golden["bpm"][i], 80))
    layout["root"] = root
    return layout


def evaluate(tmp_path, *args):
    out = tmp_path / "result.json"
    code = main(["evaluate", *map(str, args), "--json", str(out), "--cache-dir", str(tmp_path / "cache")])
    return code, out


@pytest.mark.parametrize("protocol, beat_key", [("fact", "beat_align_fact"), ("bailando", "beat_align_bailando")])
def test_evaluate_joint_dirs_reproduces_reference_numbers(golden, dirs, tmp_path, capsys, protocol, beat_key):
    code, out = evaluate(tmp_path, "--pred", dirs["pred60"], "--gt", dirs["gt60"], "--protocol", protocol,
                         "--seed-frames", 0, "--frames", "all", "--music-dir", dirs["music60"], "--gt-beat-align")
    assert code == 0
    assert f"protocol {protocol}[seed=0,frames=all]: 60 fps" in capsys.readouterr().out
    result = json.loads(out.read_text())
    expected = golden["json"]["fid_dist"][protocol]
    for key in ("FID_k", "FID_g", "Dist_k", "Dist_g"):
        np.testing.assert_allclose(result[key], expected[key], rtol=1e-4)
    assert result["counts"] == {"generated": 16, "ground_truth": 40, "beat_scored": 16}
    assert result["protocol"]["zero_start"] == (protocol == "bailando")
    names = [f"{name}.npy" for name in golden["names"][~golden["is_gt"]]]
    np.testing.assert_allclose([result["beat_scores"][name] for name in names],
                               golden[beat_key][~golden["is_gt"]], atol=1e-6)
    np.testing.assert_allclose(result["BeatAlign"], golden[beat_key][~golden["is_gt"]].mean(), atol=1e-6)
    np.testing.assert_allclose(result["GT_BeatAlign"], golden[beat_key][golden["is_gt"]].mean(), atol=1e-6)


def test_evaluate_robustdancer_at_20fps_beats_match_reference(golden, dirs, tmp_path):
    code, out = evaluate(tmp_path, "--pred", dirs["pred20"], "--gt", dirs["gt20"], "--protocol", "robustdancer",
                         "--seed-frames", 0, "--frames", "all", "--music-dir", dirs["music20"])
    assert code == 0
    result = json.loads(out.read_text())
    assert result["protocol"]["fps"] == 20 and result["protocol"]["beat_order"] == 3
    names = [f"{name}.npy" for name in golden["names"][~golden["is_gt"]]]
    np.testing.assert_allclose([result["beat_scores"][name] for name in names],
                               golden["beat_align_robustdancer"][~golden["is_gt"]], atol=1e-6)


def test_pkl_and_219d_inputs_give_the_same_numbers_as_joints(dirs, tmp_path):
    def numbers(pred, gt, protocol):
        code, out = evaluate(tmp_path, "--pred", pred, "--gt", gt, "--protocol", protocol,
                             "--seed-frames", 0, "--frames", "all", "--no-cache")
        assert code == 0
        result = json.loads(out.read_text())
        return [result[key] for key in ("FID_k", "FID_g", "Dist_k", "Dist_g")]

    # pkl at 60 fps (trans stored x scaling) vs FK joints
    np.testing.assert_allclose(numbers(dirs["pred_pkl"], dirs["gt_pkl"], "fact"),
                               numbers(dirs["pred60"], dirs["gt60"], "fact"), rtol=1e-4)
    # pkl resampled to 20 fps and our 219-D frames vs joints[::3]
    reference = numbers(dirs["pred20"], dirs["gt20"], "robustdancer")
    np.testing.assert_allclose(numbers(dirs["pred_pkl"], dirs["gt_pkl"], "robustdancer"), reference, rtol=1e-4)
    np.testing.assert_allclose(numbers(dirs["pred219"], dirs["gt20"], "robustdancer"), reference, rtol=1e-4)


def test_gt_features_are_cached_by_protocol_and_content(dirs, tmp_path):
    gt = tmp_path / "gt"
    gt.mkdir()
    for path in sorted(dirs["gt60"].iterdir())[:6]:
        (gt / path.name).write_bytes(path.read_bytes())
    args = ("--pred", dirs["pred60"], "--gt", gt, "--protocol", "fact", "--frames", "all", "--seed-frames", 10)
    first = json.loads(evaluate(tmp_path, *args)[1].read_text())
    cache = tmp_path / "cache"
    assert len(list(cache.glob("*.npy"))) == 6
    again = json.loads(evaluate(tmp_path, *args)[1].read_text())
    assert again["FID_k"] == first["FID_k"]
    assert len(list(cache.glob("*.npy"))) == 6
    evaluate(tmp_path, "--pred", dirs["pred60"], "--gt", gt, "--protocol", "bailando")
    assert len(list(cache.glob("*.npy"))) == 12  # another protocol: new entries
    changed = gt / sorted(p.name for p in gt.iterdir())[0]
    np.save(changed, np.load(changed) * 1.01)
    changed_result = json.loads(evaluate(tmp_path, *args)[1].read_text())
    assert len(list(cache.glob("*.npy"))) == 13
    assert changed_result["FID_k"] != first["FID_k"]


def test_style_accuracy_trains_saves_and_reloads_the_classifier(dirs, tmp_path):
    model = tmp_path / "style.npz"
    args = ("--pred", dirs["pred60"], "--gt", dirs["gt60"], "--protocol", "fact", "--seed-frames", 0,
            "--frames", "all", "--style", "--style-model", model)
    code, out = evaluate(tmp_path, *args)
    assert code == 0
    first = json.loads(out.read_text())
    assert model.is_file() and first["style"]["classifier"] == "trained"
    assert 0.0 <= first["Acc_S"] <= 1.0
    predicted = first["style"]["predicted"]
    labels = [inputs.music_id_of(name)[1:3] for name in predicted]
    np.testing.assert_allclose(first["Acc_S"], np.mean([predicted[n] == g for n, g in zip(predicted, labels)]))
    second = json.loads(evaluate(tmp_path, *args)[1].read_text())
    assert second["style"]["classifier"] == "loaded"
    assert second["Acc_S"] == first["Acc_S"] and second["style"]["predicted"] == predicted


def test_music_audio_is_beat_tracked_at_the_protocol_fps(tmp_path):
    sr, bpm = 10240, 120.0  # mLO4: 80 + 10 * 4 = 120 BPM
    samples = np.zeros(int(sr * 8.0), dtype=np.float32)
    rng = np.random.default_rng(0)
    for beat in np.arange(0.5, 8.0, 60.0 / bpm):
        start = int(beat * sr)
        samples[start:start + 400] = rng.uniform(-0.8, 0.8, 400) * np.exp(-np.arange(400) / 80.0)
    soundfile.write(tmp_path / "mLO4.wav", samples, sr)
    beats60 = inputs.load_music_beats(tmp_path, "mLO4", 60)
    assert len(beats60) == 480
    gaps = np.diff(np.flatnonzero(beats60))
    assert len(gaps) >= 10 and np.median(gaps) == 30  # 0.5 s at 60 fps
    beats20 = inputs.load_music_beats(tmp_path, "mLO4", 20)
    np.testing.assert_array_equal(np.flatnonzero(beats20) * 3, np.flatnonzero(beats60))


def test_resampling_strides_integer_ratios_and_interpolates_others():
    joints = np.arange(10 * 24 * 3, dtype=np.float64).reshape(10, 24, 3)
    np.testing.assert_array_equal(motion.resample(joints, 60, 20), joints[::3])
    up = motion.resample(joints, 20, 60)
    assert up.shape == (28, 24, 3)
    np.testing.assert_allclose(up[::3], joints)
    np.testing.assert_allclose(up[1], joints[0] + (joints[1] - joints[0]) / 3)


def run_failing(tmp_path, capsys, *args):
    code, out = evaluate(tmp_path, *args)
    assert code == 2
    assert not out.exists()
    assert not list(tmp_path.glob(".result.json*"))
    return capsys.readouterr().err


def copy_some(source, target, count):
    target.mkdir()
    for path in sorted(source.iterdir())[:count]:
        (target / path.name).write_bytes(path.read_bytes())
    return target


def test_bad_inputs_fail_with_clear_errors_and_no_json(dirs, tmp_path, capsys):
    gt = dirs["gt60"]
    common = ("--gt", gt, "--protocol", "fact", "--seed-frames", 0, "--frames", "all")

    wrong_shape = copy_some(dirs["pred60"], tmp_path / "shape", 3)
    np.save(wrong_shape / "gBR_sBM_cAll_d50_mBR0_ch01.npy", np.zeros((100, 5)))
    assert "gBR_sBM_cAll_d50_mBR0_ch01.npy: expected joints (T, 24, 3)" in run_failing(
        tmp_path, capsys, "--pred", wrong_shape, *common)

    one = copy_some(dirs["pred60"], tmp_path / "one", 1)
    assert "at least 2 generated dances, found 1" in run_failing(tmp_path, capsys, "--pred", one, *common)

    nan = copy_some(dirs["pred60"], tmp_path / "nan", 3)
    broken = np.load(sorted(nan.iterdir())[0])
    broken[5, 3] = np.nan
    np.save(sorted(nan.iterdir())[0], broken)
    assert "NaN" in run_failing(tmp_path, capsys, "--pred", nan, *common)

    music = copy_some(dirs["music60"], tmp_path / "music", 6)
    (music / "mBR0.npy").unlink()
    err = run_failing(tmp_path, capsys, "--pred", dirs["pred60"], *common, "--music-dir", music)
    assert "no usable music for gBR_sBM_cAll_d00_mBR0_ch02.npy (music id mBR0)" in err

    unnamed = copy_some(dirs["pred60"], tmp_path / "unnamed", 2)
    (unnamed / "dance.npy").write_bytes(sorted(unnamed.iterdir())[0].read_bytes())
    assert "dance.npy: no AIST++ music id" in run_failing(
        tmp_path, capsys, "--pred", unnamed, *common, "--music-dir", dirs["music60"])

    assert "--gt-beat-align needs --music-dir" in run_failing(
        tmp_path, capsys, "--pred", dirs["pred60"], *common, "--gt-beat-align")

    assert "--frames must be a number or 'all'" in run_failing(
        tmp_path, capsys, "--pred", dirs["pred60"], "--gt", gt, "--protocol", "fact", "--frames", "lots")

    assert "no such directory" in run_failing(tmp_path, capsys, "--pred", tmp_path / "missing", *common)

    # a crop that leaves too few frames names the file
    assert "need at least 3" in run_failing(
        tmp_path, capsys, "--pred", dirs["pred60"], *common[:-4], "--seed-frames", 239, "--frames", "all")


@pytest.mark.parametrize("command, output", [
    ("evaluate", "--json"), ("evaluate", "--style-model"),
    ("evaluate-longterm", "--json"), ("evaluate-longterm", "--plot"),
])
def test_an_output_file_that_is_a_directory_is_refused_before_any_scoring(dirs, tmp_path, capsys, command, output):
    folder = tmp_path / "taken"
    folder.mkdir()
    files = {"--json": tmp_path / "result.json", "--plot": tmp_path / "curve.png", "--style-model": None}
    files[output] = folder
    args = [command, "--pred", str(dirs["pred60"]), "--gt", str(dirs["gt60"]), "--protocol", "fact"]
    args += ["--json", str(files["--json"])]
    if command == "evaluate":
        args += ["--cache-dir", str(tmp_path / "cache")]
        args += ["--style", "--style-model", str(files["--style-model"])] if output == "--style-model" else []
    else:
        args += ["--plot", str(files["--plot"])]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err == f"error: {folder}: is a directory; give a file name\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]  # no GT feature cache, no result


def test_gt_split_reads_split_files_minus_ignore_list(dirs, tmp_path, capsys):
    root = tmp_path / "aist"
    (root / "splits").mkdir(parents=True)
    motions = copy_some(dirs["gt_pkl"], root / "motions", 40)
    names = sorted(p.stem for p in motions.iterdir())
    (root / "splits" / "crossmodal_train.txt").write_text("\n".join(names[:30]) + "\n")
    (root / "splits" / "crossmodal_val.txt").write_text("\n".join(names[30:35]) + "\n")
    # names[1] is listed twice: once in train, once here; it is one GT dance
    (root / "splits" / "crossmodal_test.txt").write_text("\n".join(names[35:] + [names[1]]) + "\n")
    (root / "ignore_list.txt").write_text(names[0] + " \n" + names[31] + "\n")
    crop = ("--seed-frames", 0, "--frames", "all")
    code, out = evaluate(tmp_path, "--pred", dirs["pred_pkl"], "--gt", root, "--gt-split", "protocol",
                         "--protocol", "robustdancer", *crop)
    assert code == 0
    assert json.loads(out.read_text())["counts"]["ground_truth"] == 29
    printed = capsys.readouterr().out
    assert (f"ground truth: 29 dances from the train split of {root} less the 1 dance of its ignore list; "
            "the protocol's GT splits\n") in printed
    assert "GT AIST++" not in printed  # the published set is no claim about this one
    code, out = evaluate(tmp_path, "--pred", dirs["pred_pkl"], "--gt", root, "--gt-split", "protocol",
                         "--protocol", "fact", *crop)
    assert json.loads(out.read_text())["counts"]["ground_truth"] == 38
    assert (f"ground truth: 38 dances from the train + val + test splits of {root} less the 2 dances of its "
            "ignore list; the protocol's GT splits\n") in capsys.readouterr().out
    code, out = evaluate(tmp_path, "--pred", dirs["pred_pkl"], "--gt", root, "--gt-split", "all",
                         "--protocol", "robustdancer", *crop)
    assert json.loads(out.read_text())["inputs"]["ground_truth"] == {
        "source": f"the train + val + test splits of {root} less the 2 dances of its ignore list; "
                  "not the protocol's GT splits (AIST++ train minus ignore list (952))",
        "dances": 38, "unscored_files": []}
    assert "ground truth: 38 dances from the train + val + test splits" in capsys.readouterr().out
    code, out = evaluate(tmp_path, "--pred", dirs["pred_pkl"], "--gt", motions, "--protocol", "robustdancer", *crop)
    assert (f"ground truth: 40 dances from the motion files in {motions}; the protocol's published numbers "
            "use AIST++ train minus ignore list (952)\n") in capsys.readouterr().out


def write_generate_folder(frames_dir, folder) -> pathlib.Path:
    """What `generate` writes by default but the mp4 and bvh: NAME.npy, NAME_joints.npy and
    NAME.pkl of every 219-D frames file of `frames_dir`."""
    for path in sorted(frames_dir.iterdir()):
        write_outputs(np.load(path), folder / path.stem, formats=("npy", "joints", "pkl"), progress=False)
    return folder


def test_a_generate_folder_scores_each_dance_once(dirs, tmp_path, capsys):
    folder = write_generate_folder(dirs["pred219"], tmp_path / "generated")
    npy_only = tmp_path / "npy_only"
    npy_only.mkdir()
    for path in folder.glob("*.npy"):
        if not path.name.endswith("_joints.npy"):
            (npy_only / path.name).write_bytes(path.read_bytes())
    common = ("--gt", dirs["gt20"], "--protocol", "robustdancer", "--seed-frames", 0, "--frames", "all",
              "--music-dir", dirs["music20"], "--no-cache")
    code, out = evaluate(tmp_path, "--pred", folder, *common)
    assert code == 0
    every_format = json.loads(out.read_text())
    printed = capsys.readouterr().out
    code, out = evaluate(tmp_path, "--pred", npy_only, *common)
    one_format = json.loads(out.read_text())
    assert every_format["counts"] == one_format["counts"] == {"generated": 16, "ground_truth": 40, "beat_scored": 16}
    for key in ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign"):
        assert every_format[key] == one_format[key], key
    assert sorted(every_format["beat_scores"]) == sorted(path.name for path in npy_only.iterdir())
    unscored = every_format["inputs"]["generated"]["unscored_files"]
    assert len(unscored) == 32 and all(name.endswith(("_joints.npy", ".pkl")) for name in unscored)
    assert (f"generated: 16 dances from {folder}; not scored: 32 more files with other formats of them "
            "(one file per dance, the first of NAME.npy, NAME.pkl, NAME.bvh, NAME_joints.npy)\n") in printed


def test_two_files_of_one_dance_that_differ_are_refused_naming_both(dirs, tmp_path, capsys):
    folder = write_generate_folder(dirs["pred219"], tmp_path / "generated")
    frames_file = sorted(folder.glob("*_mBR0_*.pkl"))[0]
    joints_file = folder / f"{frames_file.stem}_joints.npy"
    np.save(joints_file, np.load(joints_file) + np.float32(0.01))
    err = run_failing(tmp_path, capsys, "--pred", folder, "--gt", dirs["gt20"], "--protocol", "robustdancer",
                      "--seed-frames", 0, "--frames", "all", "--no-cache")
    assert err.startswith(f"error: {folder / frames_file.stem}.npy and {joints_file} are two files of dance "
                          f"{frames_file.stem} but hold different motions: joints differ by up to 0.01 m")
    # the joint files store their 20 fps (a sidecar), so under a 60 fps protocol they are the same dances
    np.save(joints_file, np.load(joints_file) - np.float32(0.01))
    code, _ = evaluate(tmp_path, "--pred", folder, "--gt", dirs["gt60"], "--protocol", "fact",
                       "--seed-frames", 0, "--frames", "all", "--no-cache")
    assert code == 0
    capsys.readouterr()
    (tmp_path / "result.json").unlink()
    # a joints file without its sidecar (as written before there were any) is read at the protocol's
    # rate, and the message names it and the flag that settles it
    joints_file.with_suffix(".json").unlink()
    err = run_failing(tmp_path, capsys, "--pred", folder, "--gt", dirs["gt60"], "--protocol", "fact",
                      "--seed-frames", 0, "--frames", "all", "--no-cache")
    assert (f"({joints_file} stores no frame rate (no {joints_file.stem}.json beside it): joint files without one "
            "are read at --joints-fps, default the protocol's fps; files of rd_jax generate from before the "
            "sidecar are 20 fps: --joints-fps 20)") in err
    code, _ = evaluate(tmp_path, "--pred", folder, "--gt", dirs["gt60"], "--protocol", "fact",
                       "--seed-frames", 0, "--frames", "all", "--no-cache", "--joints-fps", 20)
    assert code == 0


def test_dances_shorter_than_the_crop_give_one_warning_line(dirs, tmp_path, capsys):
    """The robustdancer protocol scores frames [40:440]; the 4 s dances have 80 frames."""
    code, out = evaluate(tmp_path, "--pred", dirs["pred219"], "--gt", dirs["gt20"], "--protocol", "robustdancer",
                         "--no-cache")
    assert code == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: generated dances")]
    assert warnings == [
        "warning: generated dances shorter than the 440 frames protocol robustdancer scores ([40:440] at 20 fps), "
        "so scored on fewer frames: 16 of 16 (shortest: gBR_sBM_cAll_d00_mBR0_ch02.npy, 80 frames)"]
    assert "Traceback" not in err and "warnings.warn" not in err
    assert len(json.loads(out.read_text())["inputs"]["generated"]["shorter_than_crop"]) == 16


def test_longterm_writes_json_and_png_with_anchors_every_3s(golden, tmp_path):
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir()
    gt.mkdir()
    joints = golden["joints"]
    for i in range(4):  # 5 x 4 s at 20 fps = 20 s
        np.save(pred / f"long{i}_mBR0.npy", np.concatenate([joints[(i + k) % 56] for k in range(5)])[::3])
    for i in range(12):
        np.save(gt / f"gt{i}_mBR0.npy", np.concatenate([joints[i], joints[i + 20]])[::3])
    out, plot = tmp_path / "curve.json", tmp_path / "curve.png"
    code = main(["evaluate-longterm", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--plot", str(plot)])
    assert code == 0
    result = json.loads(out.read_text())
    assert result["anchors_s"] == [3.0, 6.0, 9.0, 12.0, 15.0, 18.0]  # 19.5 s would pass the end
    assert result["generated_windows"] == [4] * 6
    assert result["gt_windows"] == 12 * 2  # 8 s GT: anchors 3 and 6
    assert all(np.isfinite(value) and value >= -1e-6 for value in result["FID_k"])
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # fewer than 2 generated files is refused and writes nothing
    for path in list(pred.iterdir())[1:]:
        path.unlink()
    out.unlink()
    plot.unlink()
    code = main(["evaluate-longterm", "--pred", str(pred), "--gt", str(gt), "--json", str(out), "--plot", str(plot)])
    assert code == 2 and not out.exists() and not plot.exists()


def test_joints_fps_resamples_generated_joint_files(golden, dirs, tmp_path):
    upsampled = tmp_path / "up"
    upsampled.mkdir()
    for path in sorted(dirs["pred20"].iterdir()):
        np.save(upsampled / path.name, motion.resample(np.load(path), 20, 60).astype(np.float32))
    common = ("--gt", dirs["gt60"], "--protocol", "fact", "--seed-frames", 0, "--frames", "all", "--no-cache")
    code, out = evaluate(tmp_path, "--pred", dirs["pred20"], "--joints-fps", 20, *common)
    assert code == 0
    resampled = json.loads(out.read_text())
    code, out = evaluate(tmp_path, "--pred", upsampled, *common)
    explicit = json.loads(out.read_text())
    for key in ("FID_k", "FID_g", "Dist_k", "Dist_g"):
        np.testing.assert_allclose(resampled[key], explicit[key], rtol=1e-6)
    # read as if at 60 fps the same files give other numbers
    code, out = evaluate(tmp_path, "--pred", dirs["pred20"], *common)
    assert abs(json.loads(out.read_text())["FID_k"] - explicit["FID_k"]) > 1e-3 * explicit["FID_k"]
