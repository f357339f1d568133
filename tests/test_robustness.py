"""What used to end in a traceback, or did the wrong thing without a word (issues 30.2, 30.3,
31.3, 31.4): each is now one line naming the file or flag and what is wrong, exit status 2
(130 for Ctrl-C, 143 for SIGTERM), nothing left behind."""
import json
import re
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import soundfile

from rd_jax import cli, motion, skeleton
from rd_jax.data import files, music
from rd_jax.errors import DataError, UserError
from rd_jax.evaluation import long_dance, metrics, protocols, scoring
from rd_jax.export.motion_files import check_motion_array, read_motion


def run(capsys, *args):
    status = cli.main([*map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def run_process(*args, timeout=240):
    return subprocess.run([sys.executable, "-m", "rd_jax", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def error_lines(err: str) -> list[str]:
    """stderr without progress bars and notes: what the user is told went wrong."""
    return [line for line in err.splitlines() if line.strip() and not line.startswith(("note:", "warning:"))]


# --- damaged checkpoints ----------------------------------------------------------------------

def damaged_copy(tiny_checkpoint, tmp_path, damage, second_step=False):
    workdir = tmp_path / "run"
    shutil.copytree(tiny_checkpoint, workdir)
    steps = workdir / "checkpoints"
    (step,) = [path for path in steps.iterdir() if path.name.isdigit()]
    if second_step:  # an earlier checkpoint to fall back on, with --step
        shutil.copytree(step, steps / "5")
    if damage == "chunk":
        target = max((path for path in (step / "params").rglob("*") if path.is_file() and path.parent.name == "d"),
                     key=lambda path: path.stat().st_size)
    else:
        target = step / "params" / "_METADATA"
    target.write_bytes(target.read_bytes()[:target.stat().st_size // 2])
    return workdir, step, target


@pytest.mark.parametrize("damage, second_step", [("chunk", False), ("metadata", True)])
def test_a_damaged_checkpoint_is_one_line_naming_the_file(tiny_checkpoint, aist_tree, tmp_path, damage, second_step):
    """Before: a truncated params chunk gave orbax's "ImportError: sys.meta_path is None" and
    "Exception ignored in coroutine" tracebacks; a truncated params/_METADATA a JSONDecodeError."""
    workdir, step, target = damaged_copy(tiny_checkpoint, tmp_path, damage, second_step)
    out = tmp_path / "out"
    result = run_process("generate", "--checkpoint", workdir, "--step", "latest", "--music",
                         aist_tree.music_dir / "mBR0.wav", "--seconds", 3, "--out", out)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr
    (line,) = error_lines(result.stderr)
    assert line.startswith(f"error: checkpoint {step} is damaged: {target} is truncated")
    assert line.endswith("the workdir's other checkpoints can be chosen with --step (5)" if second_step
                         else "the workdir holds no other checkpoint")
    assert not out.exists()
    if second_step:  # and that other checkpoint works
        result = run_process("generate", "--checkpoint", workdir, "--step", 5, "--music",
                             aist_tree.music_dir / "mBR0.wav", "--seconds", 3, "--out", out, "--formats", "npy")
        assert result.returncode == 0, result.stderr


def test_load_model_of_a_damaged_checkpoint_raises_a_user_error(tiny_checkpoint, tmp_path):
    from rd_jax import api

    workdir, step, target = damaged_copy(tiny_checkpoint, tmp_path, "chunk")
    with pytest.raises(UserError, match=f"checkpoint {step} is damaged: {target} is truncated") as error:
        api.load_model(workdir)
    assert "\n" not in str(error.value)


# --- bad places and values, checked before any work -------------------------------------------

@pytest.mark.parametrize("seconds", ["inf", "nan", "Infinity"])
def test_infinite_seconds_are_one_line(tiny_checkpoint, aist_tree, tmp_path, capsys, seconds):
    """Before: OverflowError: cannot convert float infinity to integer (nan: a message saying positive)."""
    status, _, err = run(capsys, "generate", "--checkpoint", tiny_checkpoint, "--music", aist_tree.music_dir / "mBR0.wav",
                         f"--seconds={seconds}", "--out", tmp_path / "out")
    assert status == 2
    assert err == f"error: --seconds must be positive and finite, got {float(seconds)}\n"
    assert list(tmp_path.iterdir()) == []


def test_an_output_folder_that_cannot_be_made_is_refused_before_any_work(tiny_checkpoint, aist_tree, tmp_path,
                                                                          capsys, monkeypatch):
    """Before: `generate --out /proc/x` generated the dances, then FileNotFoundError."""
    from rd_jax import api

    monkeypatch.setattr(api, "load_model", lambda *a, **k: pytest.fail("the model was loaded"))
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    before = sorted(tmp_path.rglob("*"))
    for out, message in ((pathlib_path("/proc/rd_jax_test"), "cannot write there (No such file or directory)"),
                         (a_file, f"{a_file} is not a directory"), (a_file / "sub", f"{a_file} is not a directory")):
        status, _, err = run(capsys, "generate", "--checkpoint", tiny_checkpoint, "--music",
                             aist_tree.music_dir / "mBR0.wav", "--seconds", 3, "--out", out)
        assert status == 2
        assert err == f"error: --out {out}: {message}\n"
    assert sorted(tmp_path.rglob("*")) == before


def pathlib_path(text):
    import pathlib
    return pathlib.Path(text)


@pytest.mark.parametrize("where", ["file", "under_file", "proc"])
def test_train_workdir_that_cannot_be_a_folder_is_one_line(aist_cache, tmp_path, capsys, where):
    """Before: FileExistsError / NotADirectoryError tracebacks from mkdir."""
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    workdir, message = {"file": (a_file, f"{a_file} is not a directory"),
                        "under_file": (a_file / "run", f"{a_file} is not a directory"),
                        "proc": (pathlib_path("/proc/rd_jax_run"), "cannot write there (No such file or directory)")}[where]
    status, _, err = run(capsys, "train", "--config", "tiny", "--data", aist_cache, "--workdir", workdir)
    assert status == 2
    assert err == f"error: --workdir {workdir}: {message}\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_music_that_is_a_directory_is_named_a_directory(aist_tree):
    """Before: "audio file not found" for a directory that exists."""
    with pytest.raises(DataError, match=f"^{aist_tree.music_dir}: is a directory, not an audio file"):
        music.load_audio(aist_tree.music_dir)


def test_evaluate_pred_that_is_a_file_is_named_a_file(golden, tmp_path, capsys):
    """Before: "no such directory" for a file that exists."""
    np.save(tmp_path / "dance.npy", golden["joints"][0])
    status, _, err = run(capsys, "evaluate", "--pred", tmp_path / "dance.npy", "--gt", tmp_path, "--protocol", "fact",
                         "--json", tmp_path / "r.json")
    assert status == 2
    assert err.startswith(f"error: {tmp_path / 'dance.npy'}: is a file, not a directory of motion files")


# --- arrays that are not rotations ------------------------------------------------------------

@pytest.mark.parametrize("kind", ["ones", "complex", "complex_pkl"])
def test_convert_refuses_what_is_not_rotations_without_a_numpy_warning(tmp_path, capsys, kind):
    """Before: convert wrote a pkl from an all-ones or complex 219-D array (and leaked ComplexWarning)."""
    import pickle

    source = tmp_path / ("in.pkl" if kind == "complex_pkl" else "in.npy")
    if kind == "ones":
        np.save(source, np.ones((30, motion.POSE_DIM)))
        message = "values 3..218 are not rotation matrices (frame 0 is"
    elif kind == "complex":
        np.save(source, np.ones((30, motion.POSE_DIM)) * (1 + 1j))
        message = "values are complex (dtype complex128); motion holds real numbers"
    else:
        with open(source, "wb") as handle:
            pickle.dump({"smpl_poses": np.zeros((30, 72)) * (1 + 1j), "smpl_trans": np.zeros((30, 3))}, handle)
        message = "smpl_poses is complex (dtype complex128); motion holds real numbers"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning would be an error here
        status, _, err = run(capsys, "convert", source, tmp_path / "out.pkl")
    assert status == 2
    assert err == f"error: {source}: {message}" + err[len(f"error: {source}: {message}"):]
    assert len(err.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [source.name]


def test_every_reader_checks_rotation_blocks_with_one_function(tmp_path):
    rng = np.random.default_rng(0)
    good = motion.pack_frames(rng.normal(0, 0.1, (20, 3)),
                              skeleton.axis_angle_to_matrix(rng.normal(0, 0.5, (20, 24, 3))))
    check_motion_array(good, "good")
    bad = good.copy()
    bad[7, 3:12] *= 2.0  # frame 7's root block scaled: not a rotation
    np.save(tmp_path / "bad.npy", bad)
    for reader in (lambda: check_motion_array(bad, "bad"), lambda: read_motion(tmp_path / "bad.npy")):
        with pytest.raises(DataError, match="values 3..218 are not rotation matrices \\(frame 7 is"):
            reader()
    from rd_jax import api
    with pytest.raises(UserError, match="frame 7"):
        api.load_seed_motion(bad)


# --- FID from too few ground-truth dances -----------------------------------------------------

def test_a_covariance_that_cannot_be_estimated_is_warned_about_naming_the_sizes():
    """Before: FID_g against a small GT set came out at 6e18-1e20 with no word."""
    rng = np.random.default_rng(0)
    assert scoring.check_covariance_sizes(rng.normal(size=(100, 32)), "FID_g", "geometric features") is None
    with pytest.warns(UserWarning) as caught:
        message = scoring.check_covariance_sizes(rng.normal(size=(40, 72)), "FID_k", "kinetic features")
    assert str(caught[0].message) == message
    assert message.startswith("FID_k cannot be estimated reliably from these sets: 40 ground-truth dances for 72 "
                              "features (a covariance needs more than 72; its rank here is at most 39)")
    constant = rng.normal(size=(100, 32))
    constant[:, 5] = 0.25
    with pytest.warns(UserWarning, match="1 of the 32 features constant over the ground truth"):
        scoring.check_covariance_sizes(constant, "FID_g", "geometric features")
    generated = rng.normal(size=(10, 32))
    with pytest.warns(UserWarning, match="1 of the 32 features constant over the ground truth .zero spread. "
                                         "but not over the generated dances"):
        scoring.check_covariance_sizes(constant, "FID_g", "geometric features", generated)
    generated[:, 5] = 0.25  # where the generated dances agree, the zero spread does not matter
    assert scoring.check_covariance_sizes(constant, "FID_g", "geometric features", generated) is None


def test_evaluate_says_so_in_its_output_and_json(golden, tmp_path, capsys):
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir()
    gt.mkdir()
    for i, name in enumerate(golden["names"]):
        np.save((gt if golden["is_gt"][i] else pred) / f"{name}.npy", golden["joints"][i])
    status, _, err = run(capsys, "evaluate", "--pred", pred, "--gt", gt, "--protocol", "fact", "--seed-frames", 0,
                         "--frames", "all", "--json", tmp_path / "r.json", "--no-cache", "--joints-fps", 60,
                         "--gt-joints-fps", 60)
    assert status == 0
    lines = [line for line in err.splitlines() if "cannot be estimated" in line]
    # 40 GT dances: enough for the 32 geometric features (and where the GT's are constant, so are
    # the generated dances'), not for the 72 kinetic ones
    assert [line.split(" cannot")[0] for line in lines] == ["warning: FID_k"]
    assert "40 ground-truth dances for 72 features" in lines[0]
    assert set(json.loads((tmp_path / "r.json").read_text())["fid_warnings"]) == {"k"}


# --- BeatAlign beside its chance level --------------------------------------------------------

def test_beat_align_comes_with_its_shifted_beat_baseline_and_tempo():
    """A dance that stops on every beat scores 1, its shifted baseline far less; a beat every
    10 frames at 20 fps is 120 BPM."""
    frames = 400
    beats = np.arange(20, frames, 10)
    t = np.arange(frames)
    phase = np.minimum(np.abs(t[:, None] - beats[None, :]).min(axis=1), 5) / 5.0  # 0 on the beats
    joints = np.zeros((frames, 24, 3))
    joints[:, 1:, 0] = np.cumsum(phase)[:, None] * 0.01 * np.arange(1, 24)[None, :]  # speed ~ phase
    onehot = np.zeros(frames, bool)
    onehot[beats] = True
    protocol = protocols.get_protocol("robustdancer").with_crop(0, frames=None)
    report = scoring.beat_align_with_baseline(protocol, joints, onehot)
    assert report.score == pytest.approx(scoring.beat_align(protocol, joints, onehot))
    assert report.score > 0.9 and report.shifted < 0.5
    assert report.tempo_bpm == pytest.approx(120.0)
    # the baseline is the documented one: the same shifts long_dance draws
    fractions = np.random.default_rng(long_dance.SHIFT_SEED).uniform(*long_dance.SHIFT_RANGE, size=long_dance.SHIFTS)
    expected = np.mean([scoring.beat_align(protocol, joints, np.isin(t, long_dance.shifted_beats(beats, frames, f)))
                        for f in fractions])
    assert report.shifted == pytest.approx(expected)
    assert "vs 0." in scoring.baseline_text(report) and "tempo 120.0 BPM" in scoring.baseline_text(report)


def test_evaluate_prints_and_stores_the_baseline_and_tempo(golden, tmp_path, capsys):
    pred, gt, music_dir = tmp_path / "pred", tmp_path / "gt", tmp_path / "music"
    for folder in (pred, gt, music_dir):
        folder.mkdir()
    for i, name in enumerate(golden["names"]):
        np.save((gt if golden["is_gt"][i] else pred) / f"{name}.npy", golden["joints"][i])
        np.save(music_dir / f"{name.split('_')[4]}.npy", golden["music_beats_60fps"][i])
    status, out, _ = run(capsys, "evaluate", "--pred", pred, "--gt", gt, "--protocol", "fact", "--seed-frames", 0,
                         "--frames", "all", "--music-dir", music_dir, "--json", tmp_path / "r.json", "--no-cache",
                         "--joints-fps", 60, "--gt-joints-fps", 60)
    assert status == 0
    result = json.loads((tmp_path / "r.json").read_text())
    assert set(result["beat_scores_shifted"]) == set(result["beat_scores"])
    assert result["BeatAlign_shifted"] == pytest.approx(np.mean(list(result["beat_scores_shifted"].values())))
    assert all(60 < bpm < 200 for bpm in result["music_tempo_bpm"].values())
    (line,) = [line for line in out.splitlines() if line.startswith("BeatAlign ") and "shifted" in line]
    assert line.startswith(f"BeatAlign {result['BeatAlign']:.4f} vs {result['BeatAlign_shifted']:.4f} with the beats "
                           "shifted (chance level: the same dances against their music's beats shifted later by a "
                           "random 0.2-0.8 of the median beat period (8 draws, seed 0)); music beats' tempo ")


def test_long_dance_measures_keep_their_shifted_score_and_add_the_tempo():
    rng = np.random.default_rng(3)
    joints = np.cumsum(rng.normal(0, 0.01, (300, 24, 3)), axis=0)
    beats = np.arange(45, 300, 8)
    measures = long_dance.long_dance_measures(joints, beats)
    # the shifted score as it was computed before it moved into shifted_beat_baseline
    generated = joints[40:]
    kinematic = metrics.kinematic_beats(generated, long_dance.BEAT_ORDER, root_relative=True)
    local = beats[(beats >= 40)] - 40
    fractions = np.random.default_rng(0).uniform(0.2, 0.8, size=8)
    old = np.mean([long_dance._alignment_of_kinematic_beats(kinematic, long_dance.shifted_beats(local, 260, f))
                   for f in fractions])
    assert measures["beat_align_shifted"] == old
    assert measures["tempo_bpm"] == pytest.approx(150.0)
    assert "(tempo 150 BPM)" in long_dance.format_measures("x", measures)


# --- a long song, a short dance: only what the dance needs is analysed -------------------------

def test_a_short_dance_of_a_long_song_analyses_only_its_start(tmp_path, monkeypatch):
    """Before: the whole song was decoded and analysed (61 s for a 20-minute song and 10 s)."""
    rate, seconds = 22050, 60.0
    t = np.arange(int(rate * seconds)) / rate
    song = (0.5 * np.sin(2 * np.pi * 440 * t) * (np.sin(2 * np.pi * 2 * t) > 0)).astype(np.float32)
    soundfile.write(tmp_path / "long.wav", song, rate)
    decoded = []
    original = music._decode
    monkeypatch.setattr(music, "_decode", lambda path, duration=None: decoded.append(duration) or original(path, duration))
    short = music.analyze_music(tmp_path / "long.wav", seconds=4.0)
    assert decoded == [4.0 + music.ANALYSIS_CONTEXT_S]
    assert len(short.features) == (4 + music.ANALYSIS_CONTEXT_S) * 20
    assert short.duration_s == pytest.approx(seconds, abs=1e-3)  # the song's own length still
    whole = music.analyze_music(tmp_path / "long.wav")
    assert decoded[-1] is None and len(whole.features) == seconds * 20
    # a song no longer than the dance plus the context is analysed whole, as before
    exact = music.analyze_music(tmp_path / "long.wav", seconds=seconds - 5)
    np.testing.assert_array_equal(exact.features, whole.features)
    np.testing.assert_array_equal(exact.onset_frames, whole.onset_frames)


# --- signals, concurrent writers ---------------------------------------------------------------

@pytest.mark.parametrize("signum, line, status", [(signal.SIGINT, "interrupted", 130),
                                                   (signal.SIGTERM, "terminated", 143)])
def test_a_signal_while_python_still_imports_the_command_is_one_line(signum, line, status):
    """Before: Ctrl-C in the first moments of `python -m rd_jax ...` was a KeyboardInterrupt traceback
    through importlib. While runpy imports rd_jax, sys.argv[0] is "-m": simulated here."""
    code = ("import os, signal, sys, time; sys.argv[:] = ['-m']; import rd_jax; "
            f"os.kill(os.getpid(), {int(signum)}); time.sleep(10)")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert (result.returncode, result.stderr, result.stdout) == (status, f"{line}\n", "")
    # an ordinary `import rd_jax` takes no signal over
    result = subprocess.run([sys.executable, "-c", "import signal, rd_jax; "
                             "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler, "
                             "signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)"],
                            capture_output=True, text=True, timeout=60)
    assert result.stdout == "True True\n"


def test_sigterm_while_the_mp4_is_written_is_one_line_and_leaves_nothing(tiny_checkpoint, aist_tree, tmp_path):
    """Before: SIGTERM during the mp4 write ended the process with no message and left the hidden
    temporary. Now it is Ctrl-C's path: one line, exit 143, temporaries removed. The mp4 is
    encoded while the dance is generated (a video stream in the temp folder until it is muxed):
    the signal comes once the encoder has written some of it."""
    out, temp = tmp_path / "out", tmp_path / "temp"
    temp.mkdir()
    process = subprocess.Popen([sys.executable, "-m", "rd_jax", "generate", "--checkpoint", str(tiny_checkpoint),
                                "--music", str(aist_tree.music_dir / "mBR0.wav"), "--out", str(out),
                                "--formats", "npy,mp4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env={**os.environ, "TMPDIR": str(temp)})
    deadline = time.monotonic() + 180
    while not any(path.stat().st_size for path in temp.glob("rd_jax_video_*/video.mp4")):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no mp4 was being written"
        time.sleep(0.02)
    process.send_signal(signal.SIGTERM)
    stdout, err = process.communicate(timeout=60)
    assert process.returncode == 143, err
    assert "Traceback" not in err
    assert [line for line in err.splitlines() if line.strip() and not line.startswith(("note:", "video"))] == \
        ["terminated"]
    # only finished files (the npy, if it was written before the signal); no temporary, no lock
    left = sorted(p.name for p in out.iterdir()) if out.exists() else []
    assert left in ([], ["mBR0.npy"])
    assert not list(temp.glob("rd_jax_video_*"))  # the video stream's folder went with it


def test_a_second_generate_into_a_folder_in_use_is_refused(tiny_checkpoint, aist_tree, tmp_path, capsys):
    """Before: both runs wrote the same files and reported their own dance; the last writer won."""
    out = tmp_path / "out"
    with files.output_folder_lock(out):
        status, _, err = run(capsys, "generate", "--checkpoint", tiny_checkpoint, "--music",
                             aist_tree.music_dir / "mBR0.wav", "--seconds", 3, "--out", out)
        assert status == 2
        assert err == (f"error: --out {out}: another command is writing into this folder (process {os.getpid()}); "
                       "wait for it to finish or choose another --out\n")
        assert sorted(p.name for p in out.iterdir()) == [files.LOCK_NAME]
    assert not out.exists()  # made for the lock, removed with it: nothing was written
    status, _, err = run(capsys, "generate", "--checkpoint", tiny_checkpoint, "--music",
                         aist_tree.music_dir / "mBR0.wav", "--seconds", 3, "--out", out, "--formats", "npy")
    assert status == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["mBR0.npy"]


def descendants(pid: int) -> list[int]:
    """Process ids below `pid` (from /proc)."""
    children = {}
    for stat in pathlib_path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def pid_alive(pid: int) -> bool:
    return pathlib_path(f"/proc/{pid}/status").exists()


def ignores_sigint(pid: int) -> bool:
    try:
        text = pathlib_path(f"/proc/{pid}/status").read_text()
    except OSError:
        return True  # gone
    mask = int(next(line for line in text.splitlines() if line.startswith("SigIgn:")).split()[1], 16)
    return bool(mask & (1 << (signal.SIGINT - 1)))


def test_ctrl_c_during_preprocess_with_workers_is_one_line(aist_tree, tmp_path):
    """Ctrl-C at a terminal reaches the whole process group. Before: each worker printed its own
    KeyboardInterrupt traceback after the main process's one line."""
    out = tmp_path / "cache"
    process = subprocess.Popen([sys.executable, "-m", "rd_jax", "preprocess", "--aist", str(aist_tree.aist_dir),
                                "--music", str(aist_tree.music_dir), "--out", str(out), "--workers", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 180
    while not (list(out.glob("motions/*.npz")) or list(out.glob("music/*.npz"))):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "preprocess wrote nothing"
        time.sleep(0.02)
    # every process it started (forkserver, workers, resource tracker) ignores SIGINT: only the
    # main process is interrupted, and it ends the workers
    helpers = descendants(process.pid)
    assert helpers and all(ignores_sigint(pid) for pid in helpers if pid_alive(pid)), helpers
    os.killpg(process.pid, signal.SIGINT)
    stdout, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err
    assert [line for line in err.splitlines() if line.strip() and not line.startswith("preprocess")] == ["interrupted"]


def test_the_demo_prints_beat_align_with_its_baseline_and_tempo(tiny_checkpoint, tmp_path, capsys):
    from rd_jax import demo

    status, out, err = run(capsys, "demo", "--model", tiny_checkpoint, "--clip", "tabla", "--seconds", 4,
                           "--out", tmp_path / "demo")
    assert status == 0, err
    (line,) = [line for line in out.splitlines() if line.startswith("BeatAlign ")]
    score = float(line.split()[1])
    joints = np.load(tmp_path / "demo" / "loop_tabla_joints.npy")
    beats_text = line.split("; vs ")[1]
    shifted, tempo = float(beats_text.split()[0]), float(beats_text.split("tempo ")[1].split()[0])
    assert "with the music beats shifted by a random 0.2-0.8 of a beat period (chance level)" in line
    # the printed numbers are beat_align_with_baseline's on the demo's joints and music beats
    from rd_jax import bundled
    from rd_jax.evaluation import inputs as evaluation_inputs
    source = bundled.MUSIC_DIR / bundled.BUNDLED_CLIPS["tabla"].file
    looped, _ = music.write_looped_audio(source, 4, tmp_path)
    beats = evaluation_inputs.audio_beats(looped, motion.FPS, music.start_bpm_for(source))[:len(joints)]
    protocol = protocols.get_protocol(demo.BEAT_PROTOCOL).with_crop(40, frames=None)
    report = scoring.beat_align_with_baseline(protocol, joints, beats)
    assert (score, shifted) == (round(report.score, 3), round(report.shifted, 3))
    assert tempo == round(report.tempo_bpm, 1)


# --- issue 31's table rerun: what it still found ---------------------------------------------------

@pytest.mark.parametrize("field, value, message", [
    ("joint_limit_sigmas", float("nan"), "joint_limit_sigmas must be in [0, inf), got nan"),
    ("joint_limit_sigmas", float("inf"), "joint_limit_sigmas must be in [0, inf), got inf"),
    ("upright_deg", float("nan"), "upright_deg must be in [0, 180)"),
    ("sampling_dropout", float("nan"), "sampling_dropout must be in [0, 1)"),
    ("beat_source", "bogus", "beat_source must be one of"),
    ("latent_candidates", 0, "latent_candidates must be at least 1"),
    ("latent_scale", 0.0, "latent_scale must be in (0, inf), got 0.0"),
    ("latent_scale", float("nan"), "latent_scale must be in (0, inf), got nan"),
])
def test_rollout_settings_that_cannot_be_meant_are_user_errors(field, value, message):
    from rd_jax.errors import ConfigError
    from rd_jax.rollout_config import RolloutConfig
    with pytest.raises(ConfigError, match=re.escape(message)) as raised:
        RolloutConfig(**{field: value})
    assert isinstance(raised.value, UserError) and isinstance(raised.value, ValueError)


def test_an_unknown_protocol_is_a_user_error():
    with pytest.raises(UserError, match="unknown protocol 'bogus'; choose one of"):
        protocols.get_protocol("bogus")


@pytest.mark.parametrize("interval, window, message", [
    (float("nan"), 1.0, "--interval must be a finite number of seconds"),
    (1e-6, 1.0, "--interval must be a finite number of seconds of at least one frame"),
    (3.0, float("inf"), "--window must be a finite number of seconds"),
    (3.0, 0.1, "--window must be a finite number of seconds of at least 3 frames"),
])
def test_longterm_anchors_that_cannot_be_meant_are_refused(interval, window, message):
    from rd_jax.evaluation import longterm
    with pytest.raises(UserError, match=re.escape(message)):
        longterm.longterm_curve([], [], protocols.get_protocol("robustdancer"), interval, window)


@pytest.mark.parametrize("workers, threshold, message", [
    (0, 0.6, "workers must be a whole number of processes, at least 1, got 0"),
    (-1, 0.6, "workers must be a whole number of processes, at least 1, got -1"),
    (1, -1.0, "contact threshold (--contact-threshold, contact_threshold_m_s) must be a speed in m/s above 0 and finite, got -1.0"),
    (1, 0.0, "contact threshold (--contact-threshold, contact_threshold_m_s) must be a speed in m/s above 0 and finite, got 0.0"),
    (1, float("nan"), "contact threshold (--contact-threshold, contact_threshold_m_s) must be a speed in m/s above 0 and finite, got nan"),
    (1, float("inf"), "contact threshold (--contact-threshold, contact_threshold_m_s) must be a speed in m/s above 0 and finite, got inf"),
])
def test_preprocess_refuses_impossible_workers_and_thresholds(aist_tree, tmp_path, capsys, workers, threshold,
                                                              message):
    status, _, err = run(capsys, "preprocess", "--aist", aist_tree.aist_dir, "--music", aist_tree.music_dir,
                         "--out", tmp_path / "cache", "--workers", workers, "--contact-threshold", threshold)
    assert status == 2 and error_lines(err) == [f"error: {message}"]
    assert not (tmp_path / "cache").exists()


@pytest.mark.parametrize("where", ["file", "proc"])
def test_an_output_path_the_system_refuses_is_one_line(tmp_path, capsys, where):
    """`synthdance --out` a file or under /proc: the system's refusal as one line, no traceback."""
    target = tmp_path / "a_file" if where == "file" else pathlib_path("/proc/rd_jax_no_such_dir")
    if where == "file":
        target.write_text("not a folder")
    status, _, err = run(capsys, "synthdance", "--out", target / "world" if where == "file" else target,
                         "--styles", 2, "--minutes", 2.5)
    assert status == 2 and "Traceback" not in err
    assert len(error_lines(err)) == 1 and error_lines(err)[0].startswith("error: ") and str(target) in err


def test_a_damaged_style_model_is_one_line(tmp_path):
    damaged = tmp_path / "style.npz"
    damaged.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(UserError, match="not a style classifier"):
        scoring._style_classifier(str(damaged), [], None)


def test_the_memory_plan_respects_the_address_space_limit():
    """A process under `ulimit -v` is killed at its limit however much the machine has free:
    the planner counts only what the limit leaves."""
    code = ("import resource; from rd_jax.generation import planning; "
            "print(planning.available_memory()[0]); "
            "resource.setrlimit(resource.RLIMIT_AS, (8 * 2**30, resource.RLIM_INFINITY)); "
            "print(planning.available_memory()[0])")
    lines = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    free, limited = map(float, lines)
    assert limited < min(free, 8 * 2**30)


def test_an_output_file_the_system_refuses_names_that_file(tmp_path):
    """The atomic writer's temporary is refused (a folder under /proc cannot hold it): the
    error names the file asked for, not the temporary."""
    target = pathlib_path("/proc/rd_jax_no_such_output.json")
    with pytest.raises(UserError, match=re.escape(f"{target}: cannot be written")):
        files.atomic_write_json(target, {"a": 1})
    with pytest.raises(OSError):  # an error about another file is not renamed
        with files.atomic_path(tmp_path / "out.txt"):
            open(tmp_path / "missing" / "other.txt")


def test_generate_names_the_beats_argument(tiny_checkpoint, tmp_path):
    from rd_jax import api
    from rd_jax.errors import ArgumentError
    with pytest.raises(ArgumentError, match=r"beats must be one of 'onset', 'beat_track' or None, got 'bogus'"):
        api._rollout_settings(api.load_model(tiny_checkpoint), None, "bogus")
