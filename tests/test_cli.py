"""The single entry point: every command answers --help, unknown commands fail, Ctrl-C is
one line and exit status 130."""
import signal
import subprocess
import sys
import time

import pytest

from rd_jax import cli
from rd_jax.cli import COMMANDS


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "rd_jax", *args], capture_output=True, text=True, timeout=120)


def test_top_level_help_lists_every_command():
    result = run_cli("--help")
    assert result.returncode == 0
    for name in COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    # In-process: the same dispatcher as `python -m rd_jax`, without a fresh interpreter per command.
    with pytest.raises(SystemExit) as exit_info:
        cli.main([command, "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert f"python -m rd_jax {command}" in out
    assert "--" in out  # the command documents its options


def test_command_help_through_the_real_entry_point():
    result = run_cli("convert", "--help")
    assert result.returncode == 0, result.stderr
    assert "python -m rd_jax convert" in result.stdout


def test_unknown_command_fails():
    result = run_cli("dance-please")
    assert result.returncode != 0
    assert "invalid choice" in result.stderr


def test_interrupt_is_one_line_and_exit_status_130(tmp_path):
    """SIGINT in the middle of a command's work: no traceback, nothing half-written left."""
    command = [sys.executable, "-m", "rd_jax", "synthdance", "--out", str(tmp_path / "world"), "--minutes", "60"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".world.*/music/*.wav")):  # the world is being written
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "synthdance wrote nothing"
        time.sleep(0.05)
    process.send_signal(signal.SIGINT)
    out, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    assert "Traceback" not in err
    assert [line for line in err.splitlines() if line.strip() and not line.startswith("synthdance:")] == ["interrupted"]
    assert out == "" and list(tmp_path.iterdir()) == []


def test_an_interrupt_swallowed_by_a_gc_callback_still_stops_the_command(monkeypatch, capsys):
    """Ctrl-C that lands in a garbage-collector callback (JAX registers one) is printed as
    "Exception ignored" and dropped by Python; the command must still stop: one line, 130."""
    import gc

    from rd_jax import cli
    from rd_jax.cli import demo

    def interrupted_once(phase, info):
        gc.callbacks.remove(interrupted_once)
        raise KeyboardInterrupt

    def work(args):
        gc.callbacks.append(interrupted_once)
        gc.collect()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the command's work, which the interrupt must stop
            time.sleep(0.01)
        return 0

    monkeypatch.setattr(demo, "run", work)
    started = time.monotonic()
    assert cli.main(["demo"]) == cli.INTERRUPTED
    assert time.monotonic() - started < 5
    assert interrupted_once not in gc.callbacks
    err = capsys.readouterr().err
    assert "Exception ignored" not in err and "Traceback" not in err
    assert err.strip().splitlines() == ["interrupted"]
