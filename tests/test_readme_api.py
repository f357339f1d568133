"""The README's Python API session runs as written: a doctest in an empty folder, so every shape,
name and count it shows is what the API returns."""
import doctest
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]


def readme_session() -> str:
    readme = (ROOT / "README.md").read_text()
    section = re.search(r"^## Python API\n(.*?)(?=^## |\Z)", readme, re.MULTILINE | re.DOTALL)
    assert section, "README has no Python API section"
    (session,) = re.findall(r"^```python\n(.*?)^```", section.group(1), re.MULTILINE | re.DOTALL)
    return session


def test_readme_python_api_session(tmp_path, monkeypatch):
    session = readme_session()
    for call in ("rd_jax.load_model(", "rd_jax.music_features(", "rd_jax.generate(", "rd_jax.save(",
                 "rd_jax.evaluate("):
        assert call in session
    monkeypatch.chdir(tmp_path)  # the session writes synth/ and synth_dances/ here
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # evaluate's GT feature cache
    test = doctest.DocTestParser().get_doctest(session, {}, "README.md Python API", "README.md", 0)
    report = []
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE)
    runner.run(test, out=report.append)
    assert runner.summarize(verbose=False).failed == 0, "".join(report)
    assert (tmp_path / "synth_dances" / "mPO1_sample1.bvh").is_file()
