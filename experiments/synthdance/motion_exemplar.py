"""Table 1's unpaired row with each motion style exemplar at inference (issue 30.4): the seed
itself (`seed`, the paper) and a window of another training dance of the style (`style_dance`,
what the bundled model and the `synthdance` preset use), from one trained workdir.

    .venv/bin/python experiments/synthdance/motion_exemplar.py [--work runs/synthdance] \\
        [--checkpoint rd_jax/assets/bundled_model] [--exemplars style_dance seed]

The world, the held-out dances and the style classifier are run_all.py's stages (made in
--work when missing: the world is deterministic, so it is the one the bundled model was
trained on); generation and scoring are Table 1's (common.Settings: 4 dances of 22 s per test
song, `evaluate --protocol robustdancer --style`), with `generate --motion-exemplar X` and the
checkpoint given. No training. Results: experiments/synthdance/results/motion_exemplar.json/.md.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import shutil
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import common  # noqa: E402
from rd_jax.rollout_config import MOTION_EXEMPLARS  # noqa: E402

BUNDLE = common.REPO / "rd_jax" / "assets" / "bundled_model"


def generate(paths: common.Paths, settings: common.Settings, checkpoint: pathlib.Path, exemplar: str) -> pathlib.Path:
    """Table 1's 20 s dances of `checkpoint` (its latest step) with motion exemplar `exemplar`."""
    out = paths.work / "generated_exemplar" / exemplar
    if out.is_dir():
        return out
    temporary = out.with_name(out.name + ".tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    common.run_rd_jax(["generate", "--checkpoint", checkpoint, "--step", "latest", "--music", *common.test_songs(paths),
                       "--formats", "npy", "--samples", settings.samples, "--seconds", settings.seconds,
                       "--motion-exemplar", exemplar, "--out", temporary],
                      paths.logs / f"generate_exemplar_{exemplar}.log")
    os.replace(temporary, out)
    return out


def rows(paths: common.Paths, settings: common.Settings, checkpoint: pathlib.Path, exemplars) -> list[dict]:
    common.build_world(paths, settings)
    common.link_ground_truth(paths)
    common.train_style_classifier(paths)
    result = []
    for exemplar in exemplars:
        pred = generate(paths, settings, checkpoint, exemplar)
        scores = common.evaluate(paths, f"unpaired_exemplar_{exemplar}", pred)
        extra = {**common.geometric_scores_on_varying_features(paths, pred), **common.root_drift(pred)}
        result.append(common.table_row(f"{common.MODELS['unpaired'].label}, motion exemplar {exemplar}", scores, extra))
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=pathlib.Path, default=common.REPO / "runs" / "synthdance")
    parser.add_argument("--checkpoint", type=pathlib.Path, default=BUNDLE,
                        help="trained workdir of the unpaired model (default: the bundled model)")
    parser.add_argument("--exemplars", nargs="+", choices=MOTION_EXEMPLARS, default=list(MOTION_EXEMPLARS))
    parser.add_argument("--results-dir", type=pathlib.Path, default=common.RESULTS)
    args = parser.parse_args(argv)
    settings = common.Settings()
    paths = common.Paths(args.work)
    table = rows(paths, settings, args.checkpoint.resolve(), args.exemplars)
    checkpoint = args.checkpoint.resolve()
    if checkpoint.is_relative_to(common.REPO):
        checkpoint = checkpoint.relative_to(common.REPO)
    common.write_result("motion_exemplar", {
        "rows": table, "protocol": common.PROTOCOL, "checkpoint": str(checkpoint),
        "settings": {"samples": settings.samples, "seconds": settings.seconds}}, args.results_dir)
    print(common.markdown_table(table))


if __name__ == "__main__":
    main()
