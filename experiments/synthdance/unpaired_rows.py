"""Table 1's unpaired row and its long-term FID_k curve for one unpaired training, without
retraining the three paired models: how a changed `synthdance` recipe scores on the paper's
tables, beside the ground-truth rows (issue 27).

    .venv/bin/python experiments/synthdance/unpaired_rows.py --run runs/trials/RUN [--work runs/synthdance] \\
        [--name issue27_unpaired]

`--run` is the unpaired training workdir (its latest checkpoint and its stored rollout defaults);
the world, the held-out dances, the style classifier, the generation and the scoring are
run_all.py's stages (made in --work when missing). The run is scored as the model "unpaired"
under `--work/<name>/` so run_all.py's own outputs are not touched. Writes
experiments/synthdance/results/<name>.json/.md.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import common  # noqa: E402
import run_all  # noqa: E402


class RunPaths(common.Paths):
    """run_all's layout, with the unpaired model read from `run` and its outputs kept apart."""

    def __init__(self, work, run: pathlib.Path, name: str):
        super().__init__(work)
        self.run, self.name = pathlib.Path(run).absolute(), name
        self.eval = self.work / name / "eval"  # its evaluate JSONs apart from run_all's; the classifier shared

    def train(self, model: str) -> pathlib.Path:
        return self.run if model == "unpaired" else super().train(model)

    def generated(self, model: str, long: bool = False) -> pathlib.Path:
        return self.work / self.name / ("generated_long" if long else "generated") / model


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=pathlib.Path, required=True, help="the unpaired training workdir")
    parser.add_argument("--work", type=pathlib.Path, default=common.REPO / "runs" / "synthdance")
    parser.add_argument("--name", default="issue27_unpaired", help="results file name and work subfolder")
    args = parser.parse_args(argv)
    settings = common.Settings()
    paths = RunPaths(args.work, args.run, args.name)
    run_all.prepare(paths, settings)
    rows = run_all.ground_truth_rows(paths) + run_all.model_rows(paths, settings, ("unpaired",))
    common.generate(paths, settings, "unpaired", long=True)
    curve = common.evaluate_longterm(paths, "unpaired")
    common.write_result(args.name, {"rows": rows, "longterm": curve, "run": str(args.run),
                                    **run_all.settings_record(paths, settings)})
    print(common.markdown_table(rows))
    print(f"results in {common.RESULTS / args.name}.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
