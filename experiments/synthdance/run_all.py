"""All SynthDance experiments in one resumable command: the world, its caches, the four
trainings, the bundled model, Table 1, Table 2 and the long-term FID_k curve.

    .venv/bin/python experiments/synthdance/run_all.py [--work runs/synthdance] [--quick]

Stages (each skipped when its output exists, so rerunning resumes an interrupted run):
1. `synthdance --minutes 5` (4 styles) and its paired subset (the sBM dances of train/val);
   `preprocess` of both.
2. `train --config synthdance`, two runs at a time: unpaired (all dances), paired, paired
   w/o long history, paired only MT (paired subset, `data.paired=true`); the unpaired run is
   copied into rd_jax/assets/bundled_model/ as soon as it finishes (bundle_model.py).
3. `generate`: per model 4 dances (one per stored seed) of 22 s (2 s seed + the 20 s the
   `robustdancer` protocol scores) for each test song; 3 dances of 75 s (music looped) for
   the long-term models (unpaired, paired, paired w/o long history).
4. `evaluate` against the held-out (test split) dances, Acc_S by a linear SVC trained on the
   train split's dances; GT and random-pairing rows from the held-out dances themselves;
   `evaluate-longterm` per long-term model.
5. The long-dance measures (rd_jax.evaluation.long_dance, issue 10's targets) of the
   unpaired model through the demo's code on each test song looped to 10 minutes, and of the
   held-out dances themselves (how fast, far and upright the data moves to the same songs).
Results go to experiments/synthdance/results/ (table1.json/.md, table2.json/.md,
longterm.json/.png, long_dance.json/.md). --quick runs everything at smoke-test sizes (2 styles, 4 training steps)
in runs/synthdance_quick/ to check the pipeline, not to produce numbers (about 10 minutes).
"""
from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import common  # noqa: E402


def prepare(paths: common.Paths, settings: common.Settings):
    common.build_world(paths, settings)
    common.build_paired_world(paths)
    common.preprocess(paths)


def trained(paths, settings, names, bundle_to=None):
    """Train `names`; bundle the unpaired model when `bundle_to` is a directory."""
    def on_trained(name):
        import bundle_model
        if name == "unpaired" and bundle_to is not None and not bundle_model.holds(paths.train("unpaired"), bundle_to):
            bundle_model.bundle(paths.train("unpaired"), bundle_to)
    common.train(paths, settings, names, on_trained)


def model_rows(paths, settings, names) -> list[dict]:
    """Generate and score the 20 s dances of each model: one table row each."""
    common.link_ground_truth(paths)
    common.train_style_classifier(paths)
    rows = []
    for name in names:
        common.generate(paths, settings, name)
        result = common.evaluate(paths, name, paths.generated(name))
        extra = {**common.geometric_scores_on_varying_features(paths, paths.generated(name)),
                 **common.root_drift(paths.generated(name))}
        rows.append(common.table_row(common.MODELS[name].label, result, extra))
    return rows


def ground_truth_rows(paths) -> list[dict]:
    """The held-out dances scored as if generated (with their own music, and with another test
    song's: random pairing)."""
    common.link_ground_truth(paths)
    common.train_style_classifier(paths)
    varying = {**common.geometric_scores_on_varying_features(paths, paths.gt_test), **common.root_drift(paths.gt_test)}
    gt = common.evaluate(paths, "gt", paths.gt_test)
    random = common.evaluate(paths, "gt_random", paths.gt_random, style=False)
    return [common.table_row("SynthDance GT (held-out dances)", gt, varying, ground_truth=True),
            common.table_row("SynthDance random pairing", random, varying, ground_truth=True)]


def settings_record(paths, settings) -> dict:
    import json
    config = json.loads((paths.train("unpaired") / "config.json").read_text())
    # the cache's feature statistics (in model.extensions; at the model's top in a config stored
    # before the config groups): just say so
    for holder in (config["model"], config["model"].get("extensions", {})):
        for name, values in holder.items():
            if name.endswith(("_mean", "_std")) and values:
                holder[name] = f"{len(values)} values from the cache's training split"
    return {"settings": {**settings.__dict__, "extra_overrides": list(settings.extra_overrides)},
            "protocol": common.PROTOCOL, "ground_truth": "test split of the SynthDance world",
            "train_config_unpaired": config,
            "models": {name: {"cache": m.cache, "overrides": list(m.overrides)} for name, m in common.MODELS.items()}}


def table1(paths, settings, results_dir):
    rows = ground_truth_rows(paths) + model_rows(paths, settings, ("unpaired", "paired"))
    common.write_result("table1", {"rows": rows, **settings_record(paths, settings)}, results_dir)
    return rows


def table2(paths, settings, results_dir):
    rows = model_rows(paths, settings, ("paired_only_mt", "paired_wo_long", "paired", "unpaired"))
    common.write_result("table2", {"rows": rows, **settings_record(paths, settings)}, results_dir)
    return rows


def longterm(paths, settings, results_dir):
    curves = {}
    for name in common.LONG_TERM_MODELS:
        common.generate(paths, settings, name, long=True)
        curves[common.MODELS[name].label] = common.evaluate_longterm(paths, name)
    common.write_result("longterm", {"curves": curves, **settings_record(paths, settings)}, results_dir)
    common.plot_longterm(curves, results_dir / "longterm.png")
    return curves


def long_dance(paths, settings, results_dir):
    songs = common.long_dance(paths, settings, "unpaired")
    held_out = common.held_out_long_dance(paths)
    payload = {"model": common.MODELS["unpaired"].label, "seconds": settings.long_dance_seconds,
               "songs": songs, "held_out_dances": held_out, **settings_record(paths, settings)}
    common.write_result("long_dance", payload, results_dir)
    table = common.long_dance_table(songs, held_out)
    common.files.atomic_write_text(results_dir / "long_dance.md", table)
    return table


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=pathlib.Path,
                        help="work directory (default runs/synthdance, with --quick runs/synthdance_quick)")
    parser.add_argument("--quick", action="store_true", help="smoke-test sizes (numbers meaningless)")
    parser.add_argument("--results-dir", type=pathlib.Path,
                        help="default experiments/synthdance/results, with --quick <work>/results")
    parser.add_argument("--no-bundle", action="store_true", help="do not write rd_jax/assets/bundled_model/")
    args = parser.parse_args(argv)
    # A quick run never shares a work or results directory with the full-size one.
    args.work = (args.work or common.REPO / "runs" / ("synthdance_quick" if args.quick else "synthdance")).resolve()
    args.results_dir = (args.results_dir or (args.work / "results" if args.quick else common.RESULTS)).resolve()
    if args.quick and (args.results_dir == common.RESULTS or args.work == common.REPO / "runs" / "synthdance"):
        parser.error("--quick needs its own --work and --results-dir (the full-size run's directories hold the committed results)")
    settings = common.Settings.quick() if args.quick else common.Settings()
    paths = common.Paths(args.work)
    bundle_to = None if (args.no_bundle or args.quick) else common.REPO / "rd_jax" / "assets" / "bundled_model"
    prepare(paths, settings)
    trained(paths, settings, list(common.MODELS), bundle_to)
    for rows in (table1(paths, settings, args.results_dir), table2(paths, settings, args.results_dir)):
        print(common.markdown_table(rows))
    longterm(paths, settings, args.results_dir)
    print(long_dance(paths, settings, args.results_dir))
    print(f"results in {args.results_dir}")


if __name__ == "__main__":
    main()
