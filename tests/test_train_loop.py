"""End-to-end `python -m rd_jax train` on the fixture cache: the loss falls, a SIGKILLed run
resumes bit for bit, 4 devices match 1, and bad input gives one clear line.

Runs are subprocesses sharing a persistent compilation cache, so only the first run of each
device count compiles.
"""
import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import chex
import numpy as np
import pytest

from rd_jax import cli, motion, workdir as workdir_lib
from rd_jax.data.cache import load_cache
from rd_jax.errors import CheckpointError
from rd_jax.training import train

REPO = pathlib.Path(__file__).resolve().parents[1]
STEPS = 40
FOUR_DEVICE_STEPS = 5
# Validation and checkpoints every 20 steps; the tiny preset logs every step. A learning rate
# ten times the preset's, so that 40 steps visibly learn: a fresh model already predicts "no
# change" (zero-initialised head), and improving on that takes real learning.
CADENCE = ["--set", "eval_every=20", "--set", "checkpoint_every=20", "--set", "learning_rate=1e-3"]



def read_metrics(workdir) -> list[dict]:
    """Every record of `<workdir>/metrics.jsonl`, in order."""
    path = pathlib.Path(workdir) / workdir_lib.METRICS_FILE
    return [json.loads(line) for line in path.read_text().splitlines()]

def command(cache_dir, workdir, steps, *extra):
    return [sys.executable, "-m", "rd_jax", "train", "--config", "tiny", "--data", str(cache_dir),
            "--workdir", str(workdir), "--steps", str(steps), *extra]


def environment(devices=None):
    """The subprocess environment: tests/conftest.py's shared compilation cache is inherited."""
    env = dict(os.environ)
    if devices:
        env["XLA_FLAGS"] = f"{env.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"
    return env


def start(args, env):
    return subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(process, timeout=300):
    out, err = process.communicate(timeout=timeout)
    assert process.returncode == 0, f"train failed ({process.returncode}):\n{err[-3000:]}"
    return out + err


def training_records(workdir):
    return {r["step"]: r for r in read_metrics(workdir) if "loss" in r}


def validation_records(workdir):
    return {r["step"]: r for r in read_metrics(workdir) if "validation_loss" in r}


@pytest.fixture(scope="module")
def runs(aist_cache, tmp_path_factory):
    """The uninterrupted 1-device reference run and a 4-device run, trained concurrently."""
    root = tmp_path_factory.mktemp("train_runs")
    reference = start(command(aist_cache, root / "reference", STEPS, *CADENCE), environment())
    four = start(command(aist_cache, root / "four_devices", FOUR_DEVICE_STEPS, *CADENCE),
                 environment(devices=4))
    logs = {"reference": finish(reference), "four_devices": finish(four)}
    return root, logs


def test_tiny_training_lowers_the_loss_and_checkpoints_with_validation(runs, aist_cache):
    root, logs = runs
    workdir = root / "reference"
    records = training_records(workdir)
    assert sorted(records) == list(range(1, STEPS + 1))
    losses = np.array([records[s]["loss"] for s in range(1, STEPS + 1)])
    assert np.isfinite(losses).all()
    # The pose reconstruction (rotation + 0.2 root, the paper's weights) falls from the
    # "no change" level; the contact and triplet terms of this fixture are too noisy to show it.
    reconstruction = np.array([records[s]["rotation"] + 0.2 * records[s]["root"] for s in range(1, STEPS + 1)])
    assert reconstruction[-10:].mean() < 0.75 * reconstruction[:5].mean(), reconstruction
    assert {"rotation", "root", "contact", "triplet", "grad_norm", "learning_rate"} <= set(records[1])
    assert records[STEPS]["learning_rate"] == pytest.approx(1e-3)
    validation = validation_records(workdir)
    assert sorted(validation) == [20, 40]
    # The fixture's 6 validation windows are not learnt from in 40 steps: the scores stay at
    # the "no change" level (their rotation error against the window's last frame, worked out
    # here), neither improving nor collapsing.
    sampler = train.make_sampler(load_cache(aist_cache), train.build_config("tiny", []))
    rotations = [b["motion"][0, :, motion.ROTATIONS] for b in sampler.validation_batches("val", 1)]
    no_change = np.mean([np.mean(np.square(r[40:] - r[39])) for r in rotations])
    for step in (20, 40):
        assert abs(validation[step]["validation_rotation"] / no_change - 1) < 0.25, (validation[step], no_change)
    assert validation[40] != validation[20]
    manager = workdir_lib.open_manager(workdir, read_only=True)
    assert sorted(manager.all_steps()) == [20, 40]
    assert manager.best_step() == min(validation, key=lambda s: validation[s]["validation_loss"])
    assert json.loads((workdir / "config.json").read_text())["model"]["fusion"] == "cln"
    assert (workdir / "style_seeds.npz").is_file()
    assert "training on 1 cpu device(s)" in logs["reference"]
    # a log holds no library log lines and no progress-bar drawing (carriage returns, cursor codes)
    assert "absl" not in logs["reference"] and "\r" not in logs["reference"] and "\x1b[" not in logs["reference"]


def test_sigkilled_run_resumes_bit_for_bit(runs, aist_cache):
    root, _ = runs
    workdir = root / "killed"
    args = command(aist_cache, workdir, STEPS, *CADENCE)
    process = start(args, environment())
    checkpoints = workdir / workdir_lib.CHECKPOINT_DIR
    deadline = time.monotonic() + 240
    while not (checkpoints.is_dir() and any(p.name.isdigit() for p in checkpoints.iterdir())):
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)
    process.send_signal(signal.SIGKILL)
    process.communicate()
    assert process.returncode == -signal.SIGKILL
    resumed_from = max(int(p.name) for p in checkpoints.iterdir() if p.name.isdigit())
    assert resumed_from < STEPS, "the run finished before it could be killed"

    log = finish(start(args, environment()))
    assert f"resumed from step {resumed_from}" in log
    reference, resumed = training_records(root / "reference"), training_records(workdir)
    assert sorted(resumed) == list(range(1, STEPS + 1)), "each step is logged exactly once"
    after = range(resumed_from + 1, STEPS + 1)
    assert [resumed[s] for s in after] == [reference[s] for s in after]  # identical floats
    assert validation_records(workdir) == validation_records(root / "reference")


def test_four_devices_match_one_device(runs):
    root, logs = runs
    assert "training on 4 cpu device(s)" in logs["four_devices"]
    reference, four = training_records(root / "reference"), training_records(root / "four_devices")
    assert sorted(four) == list(range(1, FOUR_DEVICE_STEPS + 1))
    for name in ("loss", "rotation", "root", "contact", "triplet", "grad_norm"):
        ours, theirs = ([run[s][name] for s in sorted(four)] for run in (four, reference))
        # Step 1 is exact up to float32 rounding: the same parameters and batch, only the order
        # of the batch reductions differs (measured: at most 2e-7 relative). A summed instead
        # of averaged gradient (grad_norm 4x) or the gradient of one shard only (grad_norm 2e-2
        # off) fails here.
        np.testing.assert_allclose(ours[0], theirs[0], rtol=1e-5, atol=1e-7, err_msg=name)
        # Later steps drift apart by an amount that depends on the CPU's rounding: Adam moves
        # every parameter by about the learning rate whatever its gradient's size, so a
        # gradient within rounding of zero can move a parameter differently, and ReLUs and the
        # triplet hinge switch. Measured on an AVX-512 Xeon, 1 vs 2 and 4 devices, seeds 0-2,
        # single- and multi-threaded Eigen: at most 4e-4 relative at steps 2-5 but up to 3e-2
        # at steps 6-10 (with float64 matmuls: 1e-3 and 9e-2). So 5 steps are compared, with
        # 25x that margin; a data-parallel bug is far outside it from step 2 on (summed
        # gradients: grad_norm 4x, loss 0.5 off at step 3; one shard's gradient: loss 6e-2
        # and root 0.2 off at step 2).
        np.testing.assert_allclose(ours[1:], theirs[1:], rtol=1e-2, atol=1e-5, err_msg=name)


def test_interrupted_training_is_one_line_and_exit_status_130(aist_cache, tmp_path):
    """Ctrl-C while the compiled steps run: one line, exit status 130, no traceback and no
    crash on the way out (tearing XLA down under a running computation could segfault)."""
    workdir = tmp_path / "run"
    process = start(command(aist_cache, workdir, STEPS, *CADENCE), environment())
    deadline = time.monotonic() + 240
    while not ((workdir / workdir_lib.METRICS_FILE).is_file() and (workdir / workdir_lib.METRICS_FILE).read_text()):
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "training logged nothing"
        time.sleep(0.02)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=120)
    assert process.returncode == 130, err[-3000:]
    assert "Traceback" not in err and err.count("interrupted") == 1, err[-3000:]
    assert err.splitlines()[-1].endswith("interrupted"), err[-3000:]  # after the progress bar's last word


def test_workdir_of_another_config_is_refused(runs, aist_cache, capsys):
    root, _ = runs
    status = cli.main(["train", "--config", "tiny", "--data", str(aist_cache), "--workdir",
                       str(root / "reference"), "--set", "model.fusion=mt"])
    err = capsys.readouterr().err
    assert status == 2
    assert "different config" in err and "model.fusion: 'cln' -> 'mt'" in err


@pytest.mark.parametrize("extra, message", [
    (["--set", "model.nope=1"], "no config field 'nope'"),
    (["--config", "huge"], "unknown training config 'huge'"),
    (["--data", "/nonexistent/cache"], "/nonexistent/cache"),
    (["--set", "data.history_frames=0"], "history_frames"),
    (["--set", "batch_size=5", "--set", "data.mirror=yes please"], "expected true or false"),
    (["--set", "model.window=200"], "split 'train' has no sequence of at least 207 frames"),
])
def test_bad_input_gives_one_clear_line(aist_cache, tmp_path, capsys, extra, message):
    args = ["train", "--config", "tiny", "--data", str(aist_cache), "--workdir", str(tmp_path / "new" / "run"),
            *extra]
    assert cli.main(args) == 2
    last = capsys.readouterr().err.splitlines()[-1]  # after any warning lines
    assert message in last and last.startswith("error: ")
    assert not (tmp_path / "new").exists()  # a refused run leaves no workdir


def test_every_split_the_run_reads_is_checked_before_any_compilation(aist_cache, tmp_path, capsys, monkeypatch):
    """A cache without validation dances is refused before anything is compiled or created."""
    cache = tmp_path / "cache"
    shutil.copytree(aist_cache, cache)
    index = json.loads((cache / "index.json").read_text())
    for entry in index["sequences"]:
        entry["split"] = "none" if entry["split"] == "val" else entry["split"]
    (cache / "index.json").write_text(json.dumps(index))

    def compile_called(*args, **kwargs):
        raise AssertionError("compiled before every split was checked")

    monkeypatch.setattr(train.jax, "jit", compile_called)
    args = ["train", "--config", "tiny", "--data", str(cache), "--workdir", str(tmp_path / "run")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.endswith("\nerror: cannot validate on split 'val': split 'val' has no sequences in the cache\n")
    assert err.count("error:") == 1 and "Traceback" not in err
    assert not (tmp_path / "run").exists()


def test_a_refusal_after_the_workdir_is_made_removes_it_but_never_an_existing_one(aist_cache, tmp_path):
    """--init-from is read once the workdir holds no checkpoint to resume from."""
    smallest = ["model.mag_after_layer=1", "model.generator_layers=1"]  # quick to trace
    config = dataclasses.replace(train.build_config("tiny", smallest), init_from=str(tmp_path / "no_such_run"))
    dataset = load_cache(aist_cache)
    with pytest.raises(CheckpointError):
        train.train_and_evaluate(config, tmp_path / "new" / "run", dataset)
    assert not (tmp_path / "new").exists()
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "notes.txt").write_text("mine")
    with pytest.raises(CheckpointError):
        train.train_and_evaluate(config, existing, dataset)
    assert (existing / "notes.txt").read_text() == "mine"


def test_divergence_is_one_clear_line(aist_cache, tmp_path, capsys, monkeypatch):
    def diverge(config, workdir, dataset):
        raise FloatingPointError("training loss is nan at step 7; the last checkpoint is at step 5 in x")

    monkeypatch.setattr(train, "train_and_evaluate", diverge)
    args = ["train", "--config", "tiny", "--data", str(aist_cache), "--workdir", str(tmp_path / "run")]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: training diverged: training loss is nan at step 7")
    assert err.count("\n") == 1


def test_ablation_switches_reach_the_sampler_and_the_model(aist_cache):
    from rd_jax.data.cache import load_cache

    config = train.build_config("tiny", ["data.paired=true", "model.fusion=mt", "model.use_long_history=false",
                                         "batch_size=2", "data.history_frames=30"])
    assert (config.model.fusion, config.model.use_long_history) == ("mt", False)
    sampler = train.make_sampler(load_cache(aist_cache), config)
    assert sampler.config["paired"] is True and sampler.config["batch_size"] == 2
    batch = sampler.next_batch()
    chex.assert_shape([batch["motion"], batch["beats"], batch["history"]], [(2, 47, 221), (2, 47), (2, 30, 221)])


def test_normalisation_and_self_feeding_reach_the_checkpoint(aist_cache, tmp_path):
    """data.normalize_* copy the cache's statistics into the saved model config (so generation
    standardises like training did), and self_fed_steps lengthens the sampled windows."""
    from rd_jax.data.cache import load_cache

    config = train.build_config("tiny", ["data.normalize_motion=true", "data.normalize_music=true",
                                         "model.root_xz_relative=true", "model.velocity_input=true",
                                         "self_fed_steps=2", "batch_size=2", "model.mag_after_layer=1",
                                         "model.generator_layers=1", "eval_every=2", "checkpoint_every=2",
                                         "data.validation_batch_size=4"], steps=2)
    dataset = load_cache(aist_cache)
    batch = train.make_sampler(dataset, config).next_batch()
    chex.assert_shape([batch["motion"], batch["beats"]], [(2, 49, 221), (2, 49)])
    validation = train.train_and_evaluate(config, tmp_path / "run", dataset)
    assert np.isfinite(validation["loss"])
    loaded = workdir_lib.load_checkpoint_for_inference(tmp_path / "run", "latest")
    for name in ("motion_mean", "motion_std", "music_mean", "music_std"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded.model_config, name), np.float32),
                                      dataset.stats[name])
    assert loaded.model_config.root_xz_relative and loaded.model_config.velocity_input
    assert loaded.config["objective"]["self_fed_steps"] == 2
