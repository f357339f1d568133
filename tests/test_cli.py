"""The single entry point: every command answers --help, unknown commands fail."""
import subprocess
import sys

import pytest

from rd_jax.cli import COMMANDS


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "rd_jax", *args], capture_output=True, text=True, timeout=120)


def test_top_level_help_lists_every_command():
    result = run_cli("--help")
    assert result.returncode == 0
    for name in COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command):
    result = run_cli(command, "--help")
    assert result.returncode == 0, result.stderr
    assert f"python -m rd_jax {command}" in result.stdout


def test_unknown_command_fails():
    result = run_cli("dance-please")
    assert result.returncode != 0
    assert "invalid choice" in result.stderr
