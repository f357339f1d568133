"""The README's architecture table is the import rule: every `rd_jax` import in the package goes
to its own layer or one its row lists, the rows only point up the table (layers point down),
training and generation never import each other, and nothing outside the CLI imports it."""
import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rd_jax"
ALL_ABOVE = "all of the above"


def architecture_rows(readme: str) -> list[tuple[list[str], list[str]]]:
    """(layer names, names it may import) per row of the README's architecture table, in order."""
    section = re.search(r"^## Architecture\n(.*?)(?=^## |\Z)", readme, re.MULTILINE | re.DOTALL)
    assert section, "README has no Architecture section"
    rows = []
    for line in section.group(1).splitlines():
        if not line.startswith("| `rd_jax"):
            continue
        names_cell, _, allowed_cell = [cell.strip() for cell in line.strip().strip("|").split("|")]
        names = re.findall(r"`(rd_jax[\w.]*)`", names_cell)
        if allowed_cell == ALL_ABOVE:
            allowed = [name for earlier, _ in rows for name in earlier]
        else:
            allowed = [] if allowed_cell == "nothing" else re.findall(r"`(rd_jax[\w.]*)`", allowed_cell)
        rows.append((names, allowed))
    return rows


ROWS = architecture_rows((ROOT / "README.md").read_text())


def layer_of(module: str) -> str | None:
    """The table name a module belongs to: the longest name that is it or a package above it
    (`rd_jax` itself only by name: it would match everything)."""
    matches = [name for names, _ in ROWS for name in names
               if module == name or (name != "rd_jax" and module.startswith(name + "."))]
    return max(matches, key=len) if matches else None


def row_of(name: str) -> int:
    return next(index for index, (names, _) in enumerate(ROWS) if name in names)


def module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str) -> list[tuple[int, str]]:
    """(line, module) of every rd_jax import, function-level ones included; `from rd_jax.x
    import y` names the module rd_jax.x.y when that is one."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names if alias.name.split(".")[0] == "rd_jax"]
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "rd_jax":
            for alias in node.names:
                candidate = f"{node.module}.{alias.name}"
                as_path = ROOT.joinpath(*candidate.split("."))
                is_module = as_path.with_suffix(".py").is_file() or (as_path / "__init__.py").is_file()
                found.append((node.lineno, candidate if is_module else node.module))
    return found


def violations(module: str, source: str) -> list[str]:
    """What is wrong with the rd_jax imports of `module` (whose text is `source`)."""
    layer = layer_of(module)
    if layer is None:
        return [f"{module} belongs to no layer of the README's architecture table"]
    row = row_of(layer)
    allowed = set(ROWS[row][0]) | set(ROWS[row][1])
    problems = []
    for line, target in imported_modules(source):
        target_layer = layer_of(target)
        if target_layer not in allowed:
            problems.append(f"{module}:{line} imports {target} ({target_layer}); {layer} may import "
                            f"{', '.join(sorted(ROWS[row][1])) or 'nothing'}")
    return problems


MODULES = sorted((module_name(path), path) for path in PACKAGE.rglob("*.py"))


def test_the_table_covers_every_module_and_points_down():
    assert len(ROWS) >= 10
    for index, (names, allowed) in enumerate(ROWS):
        for name in allowed:
            assert row_of(name) < index, f"{names[0]} may import {name}, which is not below it"
    for module, _ in MODULES:
        assert layer_of(module) is not None, f"{module} is in no row of the README's architecture table"


@pytest.mark.parametrize("module, path", MODULES, ids=[module for module, _ in MODULES])
def test_every_import_follows_the_layers(module, path):
    assert violations(module, path.read_text()) == []


def test_training_and_generation_are_peers_and_only_the_cli_imports_the_cli():
    for module, path in MODULES:
        targets = {layer_of(target) for _, target in imported_modules(path.read_text())}
        if layer_of(module) == "rd_jax.training":
            assert "rd_jax.generation" not in targets, module
        if layer_of(module) == "rd_jax.generation":
            assert "rd_jax.training" not in targets, module
        if layer_of(module) not in ("rd_jax.cli", "rd_jax.__main__"):
            assert "rd_jax.cli" not in targets, module


@pytest.mark.parametrize("module, source, wrong", [
    ("rd_jax.data.music", "from rd_jax.cli import UserError\n", "rd_jax.cli"),
    ("rd_jax.training.objective", "def f():\n    from rd_jax.generation import rollout\n", "rd_jax.generation"),
    ("rd_jax.model.config", "import rd_jax.data.music\n", "rd_jax.data"),
    ("rd_jax.export.outputs", "from rd_jax import api\n", "rd_jax.api"),
])
def test_a_wrong_way_import_is_reported(module, source, wrong):
    (problem,) = violations(module, source)
    assert f"({wrong})" in problem and module in problem
