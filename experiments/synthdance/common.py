"""Stages of the SynthDance experiments, shared by run_all.py and the per-table scripts.

Every stage runs the real `python -m rd_jax ...` commands in a subprocess (so the pipeline is
exercised unchanged), logs each command's output to `<work>/logs/`, and is skipped when its
output already exists, so an interrupted run resumes where it stopped. Outputs are written to a
temporary name first where the command itself does not do so.

Layout of the work directory (default runs/synthdance):
  world/                 `synthdance` output (AIST++ layout: world/aist, world/music)
  paired_world/aist      the paired subset (sBM dances) of the train/val splits; test unchanged
  cache/, paired_cache/  `preprocess` outputs
  train/<model>/         `train` workdirs
  generated/<model>/     20 s dances per test song; generated_long/<model>/ the long ones
  gt_test/, gt_random/   the held-out dances as files, with their own / another test song's id
  eval/                  `evaluate` / `evaluate-longterm` JSONs and the style classifier
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))
from rd_jax.data import files  # noqa: E402
RESULTS = pathlib.Path(__file__).resolve().parent / "results"
PROTOCOL = "robustdancer"


@dataclasses.dataclass(frozen=True)
class Settings:
    """Sizes of one experiment run; `quick()` is the smoke-test size."""
    minutes_per_style: float = 5.0
    styles: int = 4
    seed: int = 0
    steps: int | None = None          # None: the `synthdance` preset's steps
    samples: int = 4                  # dances per test song: the 4 stored seeds of its style
    seconds: float = 22.0             # 2 s seed + the 20 s scored by the protocol ([40:440])
    long_samples: int = 3
    long_seconds: float = 75.0        # past 60 s, music looped
    long_dance_seconds: float = 600.0  # the long-dance measures: 10 minutes per test song
    parallel_trainings: int = 2
    extra_overrides: tuple = ()

    @classmethod
    def quick(cls) -> "Settings":
        return cls(minutes_per_style=2.5, styles=2, steps=4, samples=2, seconds=4.0, long_samples=2,
                   long_seconds=9.0, long_dance_seconds=6.0, parallel_trainings=1,
                   extra_overrides=("eval_every=2", "checkpoint_every=2", "log_every=1",
                                    "data.validation_batch_size=8"))


@dataclasses.dataclass(frozen=True)
class Model:
    """One trained model: which cache it reads and its `--set` overrides of the preset."""
    name: str
    label: str
    cache: str                        # "cache" (all dances) or "paired_cache" (the paired subset)
    overrides: tuple


# "paired only CLN" of the paper (music encoder + generator, CLN fusion, paired training) has the
# same configuration here as "paired w/o long": the model has no switch that removes the motion
# style encoder, so both rows come from one training (see the README section).
# MT fusion has no conditional layer norm to carry the preset's latent, so "paired only MT" is
# the same recipe without a latent (latent_dim=0, after its rollout stops choosing among and
# widening latent draws and before fusion=mt: the overrides apply in order).
MODELS = {
    "unpaired": Model("unpaired", "Robust Dancer (unpaired)", "cache", ()),
    "paired": Model("paired", "Robust Dancer (paired)", "paired_cache", ("data.paired=true",)),
    "paired_wo_long": Model("paired_wo_long", "paired w/o long history (= paired only CLN)", "paired_cache",
                            ("data.paired=true", "model.use_long_history=false")),
    "paired_only_mt": Model("paired_only_mt", "paired only MT (w/o long history, MT fusion)", "paired_cache",
                            ("data.paired=true", "model.use_long_history=false", "rollout.latent_candidates=1",
                             "rollout.latent_scale=1", "model.latent_dim=0", "model.fusion=mt")),
}
LONG_TERM_MODELS = ("unpaired", "paired", "paired_wo_long")


class Paths:
    def __init__(self, work):
        self.work = pathlib.Path(work).absolute()
        self.world = self.work / "world"
        self.aist = self.world / "aist"
        self.music = self.world / "music"
        self.paired_aist = self.work / "paired_world" / "aist"
        self.logs = self.work / "logs"
        self.eval = self.work / "eval"
        self.style_model = self.eval / "style_classifier.npz"
        self.gt_test = self.work / "gt_test"
        self.gt_random = self.work / "gt_random"
        self.feature_cache = self.work / "feature_cache"

    def cache(self, which: str) -> pathlib.Path:
        return self.work / which

    def train(self, model: str) -> pathlib.Path:
        return self.work / "train" / model

    def generated(self, model: str, long: bool = False) -> pathlib.Path:
        return self.work / ("generated_long" if long else "generated") / model


def rd_jax(arguments, log: pathlib.Path, threads: int | None = None) -> subprocess.Popen:
    """Start `python -m rd_jax ARGUMENTS` with stdout and stderr appended to `log`."""
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    if threads is not None:  # one core per process when two run side by side
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false "
                            f"intra_op_parallelism_threads={threads}").strip()
    command = [sys.executable, "-m", "rd_jax", *map(str, arguments)]
    handle = open(log, "a")
    handle.write(f"\n$ {' '.join(command)}\n")
    handle.flush()
    return subprocess.Popen(command, cwd=REPO, stdout=handle, stderr=subprocess.STDOUT, env=env)


def run_rd_jax(arguments, log: pathlib.Path):
    """Run one command to completion; raise naming the log when it fails."""
    started = time.time()
    print(f"[{time.strftime('%H:%M:%S')}] rd_jax {' '.join(map(str, arguments[:1]))} ... (log {log})", flush=True)
    code = rd_jax(arguments, log).wait()
    if code != 0:
        raise RuntimeError(f"`python -m rd_jax {' '.join(map(str, arguments))}` failed with exit code {code}; "
                           f"see {log}")
    print(f"    done in {time.time() - started:.0f} s", flush=True)


def build_world(paths: Paths, settings: Settings):
    if (paths.world / "synthdance.json").is_file():
        return
    run_rd_jax(["synthdance", "--out", paths.world, "--styles", settings.styles,
                "--minutes", settings.minutes_per_style, "--seed", settings.seed, "--overwrite"],
               paths.logs / "synthdance.log")


def paired_names(aist_dir: pathlib.Path, split: str) -> list[str]:
    """The paired dances (situation sBM: they follow their piece's beat grid) of a split."""
    names = (aist_dir / "splits" / f"crossmodal_{split}.txt").read_text().split()
    return [name for name in names if "_sBM_" in name]


def build_paired_world(paths: Paths):
    """An AIST++ tree whose train and val splits hold only the paired dances (motions linked)."""
    if (paths.paired_aist / "splits" / "crossmodal_train.txt").is_file():
        return
    temporary = paths.paired_aist.with_name("aist.tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    (temporary / "splits").mkdir(parents=True)
    (temporary / "motions").symlink_to(paths.aist / "motions")
    shutil.copy(paths.aist / "ignore_list.txt", temporary / "ignore_list.txt")
    for split in ("train", "val"):
        (temporary / "splits" / f"crossmodal_{split}.txt").write_text("\n".join(paired_names(paths.aist, split)) + "\n")
    shutil.copy(paths.aist / "splits" / "crossmodal_test.txt", temporary / "splits" / "crossmodal_test.txt")
    os.replace(temporary, paths.paired_aist)


def preprocess(paths: Paths):
    for which, aist_dir in (("cache", paths.aist), ("paired_cache", paths.paired_aist)):
        if (paths.cache(which) / "index.json").is_file():
            continue
        run_rd_jax(["preprocess", "--aist", aist_dir, "--music", paths.music, "--out", paths.cache(which),
                    "--workers", 2], paths.logs / f"preprocess_{which}.log")


def train_arguments(paths: Paths, settings: Settings, model: Model) -> list:
    arguments = ["train", "--config", "synthdance", "--data", paths.cache(model.cache),
                 "--workdir", paths.train(model.name)]
    if settings.steps is not None:
        arguments += ["--steps", settings.steps]
    for override in model.overrides + tuple(settings.extra_overrides):
        arguments += ["--set", override]
    return arguments


def total_steps(settings: Settings) -> int:
    """Training length: settings.steps, else the `synthdance` preset's."""
    if settings.steps is not None:
        return settings.steps
    from rd_jax.training.config import get_preset
    return get_preset("synthdance").steps


def final_step(paths: Paths, settings: Settings, model: str) -> int | None:
    """The step of the run's final checkpoint, or None while it is not trained to the end (a
    run trained to fewer steps is resumed by `train` to the new length)."""
    steps = total_steps(settings)
    return steps if (paths.train(model) / "checkpoints" / str(steps)).is_dir() else None


def train(paths: Paths, settings: Settings, names, on_trained=None):
    """Train the models `names`, `settings.parallel_trainings` at a time; `on_trained(name)` is
    called as each one finishes (the bundle is made as soon as the unpaired model exists)."""
    pending = [name for name in names if final_step(paths, settings, name) is None]
    for name in names:
        if name not in pending and on_trained is not None:
            on_trained(name)
    running = {}
    threads = 1 if settings.parallel_trainings > 1 else None
    while pending or running:
        while pending and len(running) < settings.parallel_trainings:
            name = pending.pop(0)
            print(f"[{time.strftime('%H:%M:%S')}] training {name}", flush=True)
            running[name] = (rd_jax(train_arguments(paths, settings, MODELS[name]),
                                    paths.logs / f"train_{name}.log", threads), time.time())
        time.sleep(2)
        for name, (process, started) in list(running.items()):
            code = process.poll()
            if code is None:
                continue
            del running[name]
            if code != 0:
                for other, _ in running.values():
                    other.terminate()
                raise RuntimeError(f"training {name} failed with exit code {code}; see "
                                   f"{paths.logs / f'train_{name}.log'}")
            print(f"[{time.strftime('%H:%M:%S')}] trained {name} in {time.time() - started:.0f} s", flush=True)
            if on_trained is not None:
                on_trained(name)


def test_songs(paths: Paths) -> list[pathlib.Path]:
    """One audio file per test music id (the music of the held-out dances)."""
    names = (paths.aist / "splits" / "crossmodal_test.txt").read_text().split()
    music_ids = sorted({re.search(r"_(m[A-Z]{2}\d)_", name).group(1) for name in names})
    return [paths.music / f"{music_id}.wav" for music_id in music_ids]


def generate(paths: Paths, settings: Settings, model: str, long: bool = False):
    out = paths.generated(model, long)
    if out.is_dir():
        return
    temporary = out.with_name(out.name + ".tmp")
    shutil.rmtree(temporary, ignore_errors=True)
    step = final_step(paths, settings, model)
    run_rd_jax(["generate", "--checkpoint", paths.train(model), "--step", step,
                "--music", *test_songs(paths), "--formats", "npy",
                "--samples", settings.long_samples if long else settings.samples,
                "--seconds", settings.long_seconds if long else settings.seconds, "--out", temporary],
               paths.logs / f"generate{'_long' if long else ''}_{model}.log")
    os.replace(temporary, out)


def link_ground_truth(paths: Paths):
    """gt_test/: the held-out dances; gt_random/: the same dances filed under the next test song
    (a derangement over the test music ids), the "random pairing" row."""
    names = (paths.aist / "splits" / "crossmodal_test.txt").read_text().split()
    music_ids = sorted({re.search(r"_(m[A-Z]{2}\d)_", name).group(1) for name in names})
    other = {music_id: music_ids[(i + 1) % len(music_ids)] for i, music_id in enumerate(music_ids)}
    for directory, rename in ((paths.gt_test, lambda m: m), (paths.gt_random, other.get)):
        if directory.is_dir():
            continue
        temporary = directory.with_name(directory.name + ".tmp")
        shutil.rmtree(temporary, ignore_errors=True)
        temporary.mkdir(parents=True)
        for name in names:
            music_id = re.search(r"_(m[A-Z]{2}\d)_", name).group(1)
            (temporary / f"{name.replace(music_id, rename(music_id))}.pkl").symlink_to(paths.aist / "motions" / f"{name}.pkl")
        os.replace(temporary, directory)


def evaluate(paths: Paths, name: str, pred: pathlib.Path, *, style: bool = True, gt_split: str = "test") -> dict:
    """`evaluate` of `pred` against the held-out dances (style classifier trained on the train
    split's dances once, then loaded); returns its JSON."""
    result = paths.eval / f"{name}.json"
    if not result.is_file():
        paths.eval.mkdir(parents=True, exist_ok=True)  # `evaluate` saves --style-model without creating its folder
        arguments = ["evaluate", "--pred", pred, "--gt", paths.aist, "--gt-split", gt_split,
                     "--protocol", PROTOCOL, "--music-dir", paths.music, "--cache-dir", paths.feature_cache,
                     "--json", result]
        if style:
            arguments += ["--style", "--style-model", paths.style_model]
        run_rd_jax(arguments, paths.logs / f"evaluate_{name}.log")
    return json.loads(result.read_text())


def geometric_scores_on_varying_features(paths: Paths, pred: pathlib.Path) -> dict:
    """FID_g and Dist_g of `pred` against the held-out dances over only the geometric (manual)
    features that vary across those dances.

    Some of the 32 boolean relations never change in SynthDance (e.g. a hand never goes above
    the head), so their GT std is 0 and the protocol's normalisation by std + 1e-10 turns any
    generated deviation into ~1e10: FID_g then measures only those relations. Same features,
    protocol and FID as `evaluate` (rd_jax.evaluation), minus the constant columns.
    """
    sys.path.insert(0, str(REPO))
    import numpy as np
    from rd_jax.evaluation import features, inputs, metrics, protocols

    protocol = protocols.get_protocol(PROTOCOL)

    def manual(files):
        return np.stack([inputs.sequence_features(path, inputs.load_joints(path, protocol.fps), protocol,
                                                  protocol.score_range)[features.KINETIC_DIM:] for path in files])

    gt = manual(inputs.list_motion_files(paths.gt_test))
    generated = manual(inputs.list_motion_files(pred))
    varying = gt.std(axis=0) > 0
    scores = metrics.fid_and_dist(gt[:, varying], generated[:, varying])
    return {"FID_g_varying": scores["FID"], "Dist_g_varying": scores["Dist"],
            "GT_Dist_g_varying": scores["GT_Dist"], "varying_manual_features": int(varying.sum()),
            "constant_manual_features": [int(i) for i in np.flatnonzero(~varying)]}


def root_drift(pred: pathlib.Path) -> dict:
    """Means over the dances of `pred`, on the protocol's scored frames: the largest horizontal
    distance of the root joint from its first scored position (m), its lowest height (m; the
    floor is near 0 and a standing root near 0.85) and the root-relative joint speed (m/s).
    The kinetic features' upstream "energy" term grows with absolute position, so drift alone
    inflates FID_k."""
    sys.path.insert(0, str(REPO))
    import numpy as np
    from rd_jax.evaluation import inputs, protocols

    protocol = protocols.get_protocol(PROTOCOL)
    start, stop = protocol.score_range
    travel, lowest, speed = [], [], []
    for path in inputs.list_motion_files(pred):
        joints = inputs.load_joints(path, protocol.fps)[start:stop]
        root = joints[:, 0]
        travel.append(np.linalg.norm(root[:, [0, 2]] - root[0, [0, 2]], axis=1).max())
        lowest.append(root[:, 1].min())
        relative = joints - joints[:, :1]
        speed.append(np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean() * protocol.fps)
    return {"root_travel_m": float(np.mean(travel)), "root_lowest_m": float(np.mean(lowest)),
            "relative_joint_speed_m_s": float(np.mean(speed))}


def train_style_classifier(paths: Paths):
    """Acc_S's linear SVC, trained on the training split's dances (SPEC §5: GT train features)."""
    if not paths.style_model.is_file():
        evaluate(paths, "style_classifier_train_split", paths.gt_test, gt_split="train")


def evaluate_longterm(paths: Paths, model: str) -> dict:
    result = paths.eval / f"longterm_{model}.json"
    if not result.is_file():
        run_rd_jax(["evaluate-longterm", "--pred", paths.generated(model, long=True), "--gt", paths.aist,
                    "--gt-split", "test", "--protocol", PROTOCOL, "--json", result,
                    "--plot", paths.eval / f"longterm_{model}.png"], paths.logs / f"longterm_{model}.log")
    return json.loads(result.read_text())


METRICS = ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S", "FID_g_varying", "Dist_g_varying",
           "root_travel_m", "root_lowest_m")
HEADERS = ("FID_k", "FID_g", "Dist_k", "Dist_g", "BeatAlign", "Acc_S", "FID_g*", "Dist_g*",
           "root travel (m)", "root lowest (m)")


def table_row(label: str, result: dict, extra: dict | None = None, *, ground_truth: bool = False) -> dict:
    """One table row from an `evaluate` JSON plus `extra` measures (geometric_scores_on_varying_features,
    root_drift). Ground-truth rows have no FID (it is 0 against themselves)."""
    row = {"row": label, **{key: result.get(key) for key in METRICS}, **(extra or {})}
    if ground_truth:
        row["FID_k"] = row["FID_g"] = row["FID_g_varying"] = None
    row["counts"] = result["counts"]
    return row


def _number(value, decimals: int) -> str:
    if value is None:
        return "–"
    return f"{value:.{decimals}f}" if abs(value) < 1e5 else f"{value:.1e}"


def markdown_table(rows) -> str:
    lines = ["| | " + " | ".join(HEADERS) + " |", "|---|" + "---|" * len(METRICS)]
    for row in rows:
        cells = [_number(row.get(key), 3 if key in ("BeatAlign", "Acc_S") else 2) for key in METRICS]
        lines.append(f"| {row['row']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_result(name: str, payload: dict, results_dir: pathlib.Path = RESULTS):
    """results/<name>.json (atomically), and results/<name>.md when the payload has rows."""
    files.atomic_write_text(results_dir / f"{name}.json", json.dumps(payload, indent=1) + "\n")
    if "rows" in payload:
        files.atomic_write_text(results_dir / f"{name}.md", markdown_table(payload["rows"]))


def long_dance(paths: Paths, settings: Settings, model: str) -> list[dict]:
    """The long-dance measures (rd_jax.evaluation.long_dance) of `model` on each test song looped
    to settings.long_dance_seconds, through the demo's code (experiments/long_dance.py), one
    dance per song from the demo's stored seed of the song's style; cached in eval/."""
    result = paths.eval / f"long_dance_{model}.json"
    if not result.is_file():
        sys.path.insert(0, str(REPO / "experiments"))
        import long_dance as script
        script.main(["--model", str(paths.train(model)), "--seconds", str(settings.long_dance_seconds),
                     "--out", str(paths.work / "generated_long_dance" / model), "--json", str(result),
                     *[arg for song in test_songs(paths) for arg in ("--music", str(song))]])
    return json.loads(result.read_text())["songs"]


def held_out_long_dance(paths: Paths) -> list[dict]:
    """The same measures of each held-out dance (gt_test/) against its own music's beats (the
    demo's beat_track), its first 2 s taken as the seed: how the data itself moves beside the
    model's long dances. The held-out dances last 24-36 s, so each has one 20-s window."""
    import numpy as np

    from rd_jax import motion
    from rd_jax.evaluation import inputs, long_dance as measures_of

    link_ground_truth(paths)
    rows = []
    for path in sorted(paths.gt_test.glob("*.pkl")):
        music_id = inputs.music_id_of(path)
        joints = inputs.load_joints(path, motion.FPS)
        beats = inputs.load_music_beats(paths.music, music_id, motion.FPS)[:len(joints)]
        measures = measures_of.long_dance_measures(joints, np.flatnonzero(beats))
        rows.append({"music": str(paths.music / f"{music_id}.wav"), "dance": path.stem,
                     "measures": measures, "passes": measures_of.passes(measures)})
    return rows


LONG_DANCE_COLUMNS = (("window_speed_min_m_s", "slowest 20 s (m/s)", 2), ("window_speed_min_ratio", "slowest / first", 2),
                      ("travel_max_m", "travel max (m)", 1), ("torso_tilt_median_deg", "tilt median (°)", 0),
                      ("pelvis_height_p5_m", "pelvis p5 (m)", 2), ("sink_below_floor_m", "sink (m)", 2),
                      ("beat_align", "BeatAlign", 3), ("beat_align_shifted", "shifted", 3))


def long_dance_table(songs: list[dict], held_out: list[dict] = ()) -> str:
    """Markdown: one row per song of the long-dance measures and whether every target holds,
    then one per held-out dance (held_out_long_dance), named by its file; each with its length."""
    lines = ["| song | dance | " + " | ".join(header for _, header, _ in LONG_DANCE_COLUMNS) + " | targets |",
             "|---|---|" + "---|" * (len(LONG_DANCE_COLUMNS) + 1)]
    for song in [*songs, *held_out]:
        m = song["measures"]
        cells = [f"{m[key]:.{decimals}f}" for key, _, decimals in LONG_DANCE_COLUMNS]
        failed = [key for key, ok in song["passes"].items() if not ok and key != "all"]
        dance = f"{song.get('dance', 'model')} ({m['seconds']:.0f} s)"
        lines.append(f"| {pathlib.Path(song['music']).stem} | {dance} | " + " | ".join(cells) + " | "
                     + ("all met" if not failed else "fails " + ", ".join(failed)) + " |")
    return "\n".join(lines) + "\n"


def plot_longterm(curves: dict, path: pathlib.Path):
    """One PNG with the FID_k-over-time curve of every model in `curves` (label -> JSON)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(7, 4))
    for label, curve in curves.items():
        points = [(a, v) for a, v in zip(curve["anchors_s"], curve["FID_k"]) if v is not None]
        axis.plot(*zip(*points), marker="o", markersize=3, label=label)
    axis.set_xlabel("time (s); music looped past its end")
    axis.set_ylabel("FID$_k$ of the 1 s window")
    axis.set_yscale("log")  # the models differ by orders of magnitude
    axis.set_title("SynthDance long-term synthesis: FID$_k$ over time")
    axis.grid(alpha=0.3)
    axis.legend()
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp.png")
    figure.savefig(temporary, dpi=120)
    plt.close(figure)
    os.replace(temporary, path)
