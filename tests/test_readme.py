"""The README's commands: the two-command quick start matches .ci/run, and every
`python -m rd_jax ...` or `rd-jax ...` line in its code blocks names a known command with valid
arguments."""
import argparse
import importlib
import pathlib
import re
import shlex

import pytest

from rd_jax.cli import COMMANDS

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
INSTALL = "python3 -m venv .venv && .venv/bin/pip install -r requirements.txt && "


def code_block_lines(markdown: str) -> list[str]:
    """Every non-empty line inside ``` fences, stripped."""
    blocks = re.findall(r"^\s*```[^\n]*\n(.*?)^\s*```", markdown, re.MULTILINE | re.DOTALL)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def section(markdown: str, title: str) -> str:
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", markdown, re.MULTILINE | re.DOTALL)
    assert match, f"README has no section {title!r}"
    return match.group(1)


def rd_jax_invocations() -> list[str]:
    """What follows `-m rd_jax` or the `rd-jax` console script in every code line that runs one."""
    invocations = []
    for line in code_block_lines(README):
        for entry in ("-m rd_jax", "bin/rd-jax"):
            if entry in line:
                invocations.append(line[line.index(entry) + len(entry):])
    return invocations


def test_quick_start_is_two_commands_and_the_test_one_is_what_ci_runs():
    commands = code_block_lines(section(README, "Quick start"))
    assert commands == [INSTALL + ".venv/bin/python -m rd_jax demo", INSTALL + ".venv/bin/python -m pytest -q -n 2"]
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert commands[1] in ci_lines
    assert [line for line in ci_lines if "pytest" in line and not line.startswith("#")
            and "echo" not in line] == [commands[1]]


def test_readme_runs_the_commands_a_newcomer_needs():
    commands = [shlex.split(rest)[0] for rest in rd_jax_invocations()]
    for needed in ("demo", "preprocess", "train", "generate", "evaluate"):
        assert needed in commands, needed
    assert any(re.search(r"train .*--config paper", rest) for rest in rd_jax_invocations())
    assert any(re.search(r"evaluate .*--protocol robustdancer", rest) for rest in rd_jax_invocations())


@pytest.mark.parametrize("invocation", rd_jax_invocations())
def test_every_readme_invocation_is_a_known_command_with_valid_arguments(invocation):
    name, *arguments = shlex.split(invocation, comments=True)
    assert name in COMMANDS, f"README runs unknown command {name!r}"
    parser = argparse.ArgumentParser(prog=f"python -m rd_jax {name}", exit_on_error=False)
    importlib.import_module(COMMANDS[name][0]).add_arguments(parser)
    try:
        parser.parse_args(arguments)
    except SystemExit:  # argparse exits on a missing required argument even without exit_on_error
        pytest.fail(f"README line `python -m rd_jax {invocation.strip()}` does not parse")
