"""experiments/misuse_cases.py: the table of misuse cases is well formed, its classifier sorts
outcomes into the issue's categories, and a few cheap cases (argument parsing, a malicious
pickle) run through its runner against this tree come out as they should."""
import pathlib
import signal
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import misuse_cases  # noqa: E402


def test_the_table_is_well_formed():
    names = [case.name for case in misuse_cases.CASES]
    assert len(names) >= 150
    assert len(set(names)) == len(names), "case names must be unique"
    for case in misuse_cases.CASES:
        assert sum(x is not None for x in (case.argv, case.code, case.driver)) == 1, case.name
        assert case.expect in ("error", "run", "either", "warn", "signal"), case.name
        if case.expect in ("error", "either", "warn", "signal"):
            assert case.keys, f"{case.name}: an error case lists the keywords its message must contain"
        if case.expect == "signal":
            assert case.signal is not None, case.name
        assert set(case.needs) <= {"aist", "cache", "ckpt", "eval"}, case.name
        assert case.what and "\n" not in case.what, case.name
    # the cases issue 31 names are in the table
    for name in ("api_generate_music_none", "api_generate_samples_2.5", "api_generate_key_int",
                 "api_generate_features_100x5", "api_generate_onset_negative", "api_save_formats_empty",
                 "api_save_formats_str", "api_load_model_damaged_chunk", "generate_seconds_1e9",
                 "generate_samples_10000", "generate_sigterm_mp4", "generate_out_two_writers",
                 "preprocess_ctrl_c_workers", "train_set_lr_negative", "convert_npy_complex", "convert_npy_ones",
                 "generate_music_dir", "evaluate_pred_is_file", "evaluate_small_gt", "train_set_batch_1000"):
        assert name in names, name


def result(rc=2, stderr="", stdout="", **extra):
    return {"rc": rc, "stderr": stderr, "stdout": stdout, "timed_out": False, "signal_sent": None,
            "leftovers": [], "stray": [], **extra}


def test_the_classifier():
    case = misuse_cases.Case(name="x_y", what="x", argv=("x",), keys=["--seconds", ("nan", "finite")])
    classify = misuse_cases.classify
    usage = "usage: python -m rd_jax generate [-h]\n       [--seconds S]\n"
    assert classify(case, result(stderr="error: --seconds must be finite, got nan\n"), None)[0] == "clean_error"
    assert classify(case, result(stderr=usage + "python -m rd_jax generate: error: argument --seconds: invalid "
                                 "float value: 'nan'\n"), None)[0] == "clean_error"
    assert classify(case, result(stderr="note: a note\nerror: bad value\n"), None)[0] == "cryptic"
    assert classify(case, result(stderr="error: --seconds nan\n" + "more\n" * 4), None)[0] == "cryptic"
    assert classify(case, result(stderr="Traceback (most recent call last):\n  x\nValueError: nan\n"),
                    None)[0] == "traceback"
    assert classify(case, result(rc=0), None)[0] == "wrong_silently"
    assert classify(case, result(stderr="error: --seconds nan", leftovers=[".a.tmp"]), None)[0] == "wrong_silently"
    assert classify(case, result(stderr="error: --seconds nan"), "MARKER created")[0] == "wrong_silently"
    assert classify(case, result(rc=1, stderr="MemoryError\n"), None)[0] == "killed"
    assert classify(case, result(rc=-9), None)[0] == "killed"
    assert classify(case, result(timed_out=True), None)[0] == "timeout"
    runs = misuse_cases.Case(name="x_z", what="x", argv=("x",), expect="run")
    assert classify(runs, result(rc=0), None)[0] == "ran"
    assert classify(runs, result(rc=0), "output missing")[0] == "wrong_silently"
    assert classify(runs, result(rc=2, stderr="error: no"), None)[0] == "refused"
    warns = misuse_cases.Case(name="x_w", what="x", argv=("x",), expect="warn", keys=["FID"])
    assert classify(warns, result(rc=0, stderr="warning: FID_k cannot be estimated\n"), None)[0] == "ran"
    assert classify(warns, result(rc=0), None)[0] == "wrong_silently"
    stopped = misuse_cases.Case(name="x_s", what="x", argv=("x",), expect="signal", keys=["terminated"],
                                signal=misuse_cases.Signal(signal.SIGTERM))
    sent = {"signal_sent": "SIGTERM after 1 s"}
    assert classify(stopped, result(rc=143, stderr="generate: 3/4\nterminated\n", **sent), None)[0] == "clean_error"
    assert classify(stopped, result(rc=-15, **sent), None)[0] == "cryptic"
    assert classify(stopped, result(rc=-15, leftovers=["out/.a.mp4.tmp.mp4"], **sent), None)[0] == "wrong_silently"
    assert classify(stopped, result(rc=0), None)[0] == "harness"


CHEAP = {"top_no_command": "clean_error", "top_help": "ran", "synthdance_styles_0": "clean_error",
         "convert_pkl_malicious": "clean_error", "convert_fps_abc": "clean_error"}


def test_cheap_cases_through_the_runner(tmp_path):
    cases = [case for case in misuse_cases.CASES if case.name in CHEAP]
    assert len(cases) == len(CHEAP) and all(case.cheap for case in cases)
    results = misuse_cases.run_table(cases, ROOT, tmp_path / "fixtures", jobs=2, progress=False)
    assert {r["name"]: r["category"] for r in results} == CHEAP, [(r["name"], r["reason"]) for r in results]
    malicious = next(r for r in results if r["name"] == "convert_pkl_malicious")
    assert "in.pkl" in malicious["reason"]


def test_stored_outcomes_are_classified_again_by_the_current_table():
    stored = {"name": "top_no_command", "category": "cryptic", "reason": "old keywords", "rc": 2, "stdout": "",
              "stderr": "usage: python -m rd_jax [-h] <command> ...\npython -m rd_jax: error: the following "
                        "arguments are required: <command>\n", "timed_out": False, "signal_sent": None,
              "problem": None, "leftovers": [], "stray": []}
    (again,) = misuse_cases.reclassify([stored, {**stored, "name": "no_longer_a_case"}])
    assert again["category"] == "clean_error"
