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


# Links: every relative link and #anchor in the README and the write-ups beside it resolves.
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "experiments").glob("**/README.md")),
             *sorted((ROOT / "docs").glob("**/*.md"))]
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def prose(markdown: str) -> str:
    """The text outside ``` fences and `code spans` (links in code are not links)."""
    without_fences = re.sub(r"^\s*```.*?^\s*```[^\n]*$", "", markdown, flags=re.MULTILINE | re.DOTALL)
    return re.sub(r"(`+).*?\1", "", without_fences, flags=re.DOTALL)


def heading_anchors(markdown: str) -> set[str]:
    """The anchors GitHub gives the headings: lower case, punctuation dropped (letters, digits,
    `_`, `-` and spaces kept), spaces to hyphens, repeats numbered -1, -2, ..."""
    anchors, seen = set(), {}
    for line in prose_lines(markdown):
        match = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not match:
            continue
        slug = re.sub(r"[^\w\- ]", "", match.group(1).replace("`", "").lower()).replace(" ", "-")
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        anchors.add(slug if count == 0 else f"{slug}-{count}")
    return anchors


def prose_lines(markdown: str) -> list[str]:
    """Lines outside ``` fences (headings keep their inline code: GitHub slugs its text)."""
    lines, fenced = [], False
    for line in markdown.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced:
            lines.append(line)
    return lines


def broken_links(document: pathlib.Path, root: pathlib.Path = ROOT) -> list[str]:
    """Each relative link of `document` whose file is missing (or outside `root`) or whose
    #anchor is no heading of the Markdown file it names."""
    text = document.read_text()
    broken = []
    for target in LINK.findall(prose(text)):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        linked = (document.parent / path_part).resolve() if path_part else document.resolve()
        if not linked.exists() or not linked.is_relative_to(root.resolve()):
            broken.append(f"{target}: no such file")
        elif anchor and linked.suffix == ".md" and anchor not in heading_anchors(linked.read_text()):
            broken.append(f"{target}: no heading with that anchor")
    return broken


def test_heading_anchors_are_githubs():
    headings = ("# Closed-loop stability: what it took\n## The authors' released model\n"
                "### `rd_jax.generate` and beat_dip\n## Long dances\n## Long dances\n"
                "```\n# not a heading\n```\n")
    assert heading_anchors(headings) == {"closed-loop-stability-what-it-took", "the-authors-released-model",
                                         "rd_jaxgenerate-and-beat_dip", "long-dances", "long-dances-1"}


def test_broken_links_are_found(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "other.md").write_text("# Other page\n\n## A section\n")
    page = tmp_path / "README.md"
    page.write_text("# Top\n\n[ok](docs/other.md#a-section) [ok](#top) ![img](docs/other.md) "
                    "[web](https://example.org/x) `[code](missing.md)`\n"
                    "[bad file](docs/missing.md) [bad anchor](docs/other.md#no-such) [bad here](#nowhere) "
                    "[outside](../elsewhere.md)\n```\n[in a block](nothing.md)\n```\n")
    assert broken_links(page, root=tmp_path) == [
        "docs/missing.md: no such file", "docs/other.md#no-such: no heading with that anchor",
        "#nowhere: no heading with that anchor", "../elsewhere.md: no such file"]


@pytest.mark.parametrize("document", DOCUMENTS, ids=lambda path: str(path.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(document):
    assert broken_links(document) == []


def test_readme_links_each_experiment_write_up():
    links = {target.partition("#")[0] for target in LINK.findall(prose(README))}
    assert {"experiments/synthdance/README.md", "docs/long_dances.md"} <= links
    assert len(README.splitlines()) <= 500
