"""JAX's persistent compilation cache: on by default in the user's cache folder, off with
RD_JAX_NO_COMPILATION_CACHE=1, an explicit JAX_COMPILATION_CACHE_DIR respected."""
import json
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]

# imports rd_jax (and jax, before or after it), compiles one program and says where the cache is
SCRIPT = """
import json, sys
if sys.argv[1] == "jax-first":
    import jax
import rd_jax
import jax, jax.numpy as jnp
events = []
jax.monitoring.register_event_listener(lambda event, **kwargs: events.append(event))
jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.arange(5.0)).block_until_ready()
print(json.dumps({"dir": jax.config.jax_compilation_cache_dir,
                  "hit": "/jax/compilation_cache/cache_hits" in events}))
"""


def run(tmp_path, order="rd_jax-first", hits=False, **env):
    base = {key: value for key, value in os.environ.items()
            if key not in ("JAX_COMPILATION_CACHE_DIR", "RD_JAX_NO_COMPILATION_CACHE", "XDG_CACHE_HOME")}
    base.update({"HOME": str(tmp_path / "home"), "PYTHONPATH": str(REPO),
                 # store even this tiny program (JAX keeps only those compiled in over 1 s)
                 "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}, **env)
    result = subprocess.run([sys.executable, "-c", SCRIPT, order], env=base, capture_output=True, text=True,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    answer = json.loads(result.stdout.strip().splitlines()[-1])
    return (answer["dir"], answer["hit"]) if hits else answer["dir"]


def entries(folder):
    return [p for p in pathlib.Path(folder).rglob("*") if p.is_file()] if pathlib.Path(folder).exists() else []


def test_on_by_default_in_the_users_cache_folder(tmp_path):
    folder = tmp_path / "home" / ".cache" / "rd_jax" / "jax"
    assert run(tmp_path) == str(folder)
    assert entries(folder)
    # XDG_CACHE_HOME moves it; so does importing jax before rd_jax not stop it
    xdg = tmp_path / "xdg"
    assert run(tmp_path, "jax-first", XDG_CACHE_HOME=str(xdg)) == str(xdg / "rd_jax" / "jax")
    assert entries(xdg / "rd_jax" / "jax")


def test_a_second_process_loads_from_the_cache(tmp_path):
    folder = tmp_path / "home" / ".cache" / "rd_jax" / "jax"
    assert run(tmp_path, hits=True) == (str(folder), False)
    before = sorted(p.name for p in entries(folder))
    assert before
    assert run(tmp_path, hits=True) == (str(folder), True)
    assert sorted(p.name for p in entries(folder)) == before  # the same program: nothing new written


def test_turned_off_by_the_environment_variable(tmp_path):
    assert run(tmp_path, RD_JAX_NO_COMPILATION_CACHE="1") is None
    assert run(tmp_path, "jax-first", RD_JAX_NO_COMPILATION_CACHE="1") is None
    assert not (tmp_path / "home" / ".cache").exists()


def test_an_explicit_jax_cache_folder_is_respected(tmp_path):
    chosen = tmp_path / "chosen"
    assert run(tmp_path, JAX_COMPILATION_CACHE_DIR=str(chosen)) == str(chosen)
    assert entries(chosen)
    assert not (tmp_path / "home" / ".cache").exists()


def test_this_test_session_uses_its_own_cache():
    """conftest.py points JAX at a per-session folder before rd_jax is imported: kept."""
    import jax

    import rd_jax  # noqa: F401

    assert os.environ["JAX_COMPILATION_CACHE_DIR"] == jax.config.jax_compilation_cache_dir
    assert "rd_jax_xla_cache_" in jax.config.jax_compilation_cache_dir
