"""The package as pip builds it: the wheel holds every module, the bundled assets and the `rd-jax`
console script, and declares the pinned requirements."""
import configparser
import pathlib
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def requirement_lines(text: str) -> set[str]:
    return {line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> zipfile.ZipFile:
    """The wheel pip builds from a copy of the source (so no build files land in the checkout),
    offline, with the setuptools already installed."""
    work = tmp_path_factory.mktemp("wheel")
    source = work / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source)
    shutil.copytree(ROOT / "rd_jax", source / "rd_jax", ignore=shutil.ignore_patterns("__pycache__"))
    result = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                             "--wheel-dir", str(work / "dist"), str(source)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    (path,) = (work / "dist").glob("rd_jax-*.whl")
    with zipfile.ZipFile(path) as archive:
        yield archive


def test_pyproject_pins_exactly_the_requirements():
    project = PYPROJECT["project"]
    declared = set(project["dependencies"]) | set(project["optional-dependencies"]["test"])
    assert declared == requirement_lines((ROOT / "requirements.txt").read_text())


def test_wheel_holds_every_module_and_asset(wheel):
    names = set(wheel.namelist())
    package = ROOT / "rd_jax"
    shipped = {str(path.relative_to(ROOT)) for path in package.rglob("*")
               if path.is_file() and "__pycache__" not in path.parts}
    assert any(name.startswith("rd_jax/assets/bundled_model/checkpoints/") for name in shipped)
    assert shipped <= names, sorted(shipped - names)[:5]


def test_wheel_declares_the_console_script_and_the_requirements(wheel):
    dist_info = next(name.split("/")[0] for name in wheel.namelist() if name.endswith(".dist-info/METADATA"))
    entry_points = configparser.ConfigParser()
    entry_points.read_string(wheel.read(f"{dist_info}/entry_points.txt").decode())
    assert dict(entry_points["console_scripts"]) == {"rd-jax": "rd_jax.cli:main"}
    metadata = wheel.read(f"{dist_info}/METADATA").decode().splitlines()
    runtime = {line.removeprefix("Requires-Dist: ") for line in metadata
               if line.startswith("Requires-Dist: ") and "extra ==" not in line}
    assert runtime == set(PYPROJECT["project"]["dependencies"])


def test_console_script_name_shows_in_help(monkeypatch, capsys):
    from rd_jax import cli

    monkeypatch.setattr(sys, "argv", ["/venv/bin/rd-jax", "generate", "--help"])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith("usage: rd-jax generate")
