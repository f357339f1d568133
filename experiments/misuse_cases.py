"""A table of bad or awkward input, faults and misuse of rd_jax's command line and Python API,
run against one source tree, each outcome classified (issue 31: "rerun of the whole table of
cases", counts before -> after).

Every case is a small description plus how to run it: a command line (`python -m rd_jax ...`)
or a Python snippet (the API), in a fresh temporary directory with small inputs, in its own
process (new session, RLIMIT_AS 6 GB unless --memory-gb, a timeout), optionally sent a signal once it is busy.
The tree under test is imported through PYTHONPATH (cwd is the case's directory), so the same
table runs against the old code (`--tree /work/rd_old`) and the new one. A flag the tree does
not have is still passed: its "unrecognized arguments" error is what that tree did.

Each case expects one of: `error` (a clean refusal), `run` (exit 0 and its outputs, nothing left
behind), `either` (valid but doubtful input: a clean refusal or a correct run), `warn` (a clean
refusal, or a run with a warning or note that names the keywords: input that must not pass
without a word), `signal` (exit 130/143 with its one line, nothing left behind).

Outcomes (the issue's categories, plus two more):
  clean_error     nonzero exit (the API: a raised rd_jax UserError) with a message of at most 3
                  lines (notes, warnings and argparse's usage block not counted) that contains
                  the case's keywords (the flag, file or value it is about); a handled signal
                  (exit 130/143 with its one line) counts here too
  ran             valid-but-awkward input that ran and did what the case expects (exit 0, its
                  outputs present, nothing left behind)
  traceback       "Traceback" or "Exception ignored" in the output
  cryptic         an error without a traceback whose message lacks a keyword, has more than
                  3 lines, or is missing (a signal that killed the process without a word)
  wrong_silently  exit 0 where an error was expected, or a wrong outcome or side effect: a
                  temporary or lock left behind, both of two writers succeeding, a marker file
                  created by a malicious pickle, processes left running, outputs missing
  timeout         ran past its timeout (killed by the harness)
  killed          died of a signal nobody sent, or ran out of memory (MemoryError, bad_alloc)
  refused         a valid input the case expects to run was refused with an error
  harness         the harness's own failure: the case could not be set up, or the command
                  finished before its signal could be sent

Shared inputs are built once per tree under --fixtures (default /tmp/rd_misuse_fixtures): a
synthetic AIST++ tree (19 dances, 6 click-track songs of 8 s), joints for evaluate, a copy of
the bundled model, and the tree's own preprocessed cache of the AIST++ tree. Every child
shares one JAX compilation cache there and a HOME there (nothing is written to the user's).

usage:
  python experiments/misuse_cases.py --tree /work/rd_old --json old.json [--jobs 2]
  python experiments/misuse_cases.py --tree . --json new.json --only 'convert_*,generate_seconds_*'
  python experiments/misuse_cases.py --list [--only PATTERN]
  python experiments/misuse_cases.py --compare old.json new.json   (counts before -> after)
  python experiments/misuse_cases.py --reclassify new.json --json new2.json   (after editing keywords)

Run it with the project's Python (numpy and soundfile are needed to write the inputs); under
`nice -n 19` on a busy machine (its children inherit the niceness).
"""
from __future__ import annotations

import argparse
import collections
import concurrent.futures
import contextlib
import dataclasses
import fnmatch
import hashlib
import json
import os
import pathlib
import pickle
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
import zipfile

import numpy as np

CATEGORIES = ("clean_error", "ran", "traceback", "cryptic", "wrong_silently", "timeout", "killed", "refused",
              "harness")
CLEAN = ("clean_error", "ran")
MEMORY_LIMIT = 6 * 1024 ** 3  # RLIMIT_AS of every case's process (--memory-gb)
DEFAULT_TIMEOUT = 240.0       # seconds; JAX cases on 2 busy cores take 10-60 s
MESSAGE_LINES = 3             # a clean message has at most this many lines


# ---------------------------------------------------------------------------------------------
# The table's entries

@dataclasses.dataclass(frozen=True)
class Signal:
    """Send `signum` `after` seconds after the first of: one of `globs` (relative to the case
    directory, recursive `**`) matches, the command has started `children` processes (workers),
    `delay` seconds have passed since the start. `group`: to the whole process group, as Ctrl-C
    at a terminal does."""
    signum: int
    globs: tuple = ()
    delay: float = 60.0
    after: float = 0.3
    group: bool = False
    children: int = 0


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    what: str                       # one line: the input and what should happen
    argv: tuple | None = None       # `python -m rd_jax` arguments, {placeholders} (see Context.paths)
    code: str | None = None         # or a Python snippet (the API; see API_PRELUDE)
    driver: str | None = None       # or a Python script that runs commands itself (concurrent writers)
    expect: str = "error"           # error | run | either | warn | signal
    keys: tuple = ()                # the message must contain each (a str, or a tuple of alternatives)
    setup: object = None            # setup(ctx): writes the case's inputs into ctx.dir
    check: object = None            # check(ctx, result) -> None, or what is wrong ("either": if it ran)
    needs: tuple = ()               # shared fixtures: aist, cache, ckpt, eval
    signal: Signal | None = None
    timeout: float = DEFAULT_TIMEOUT
    cheap: bool = False             # no JAX, no model: answered in about a second

    @property
    def group(self) -> str:
        return self.name.split("_")[0]

    def keys_text(self) -> list[str]:
        return [" or ".join(k) if isinstance(k, tuple) else k for k in self.keys]


CASES: list[Case] = []


def cli(name, what, argv, expect="error", keys=(), **kwargs):
    """A command-line case; `argv` is split like a shell line, then each word formatted."""
    CASES.append(Case(name=name, what=what, argv=tuple(shlex.split(argv)), expect=expect,
                      keys=tuple(keys), **kwargs))


def api(name, what, code, expect="error", keys=(), **kwargs):
    CASES.append(Case(name=name, what=what, code=textwrap.dedent(code).strip(), expect=expect,
                      keys=tuple(keys), **kwargs))


def driver(name, what, code, expect="error", keys=(), **kwargs):
    CASES.append(Case(name=name, what=what, driver=textwrap.dedent(code).strip(), expect=expect,
                      keys=tuple(keys), **kwargs))


def flag(name: str, *more: str) -> tuple:
    """The keyword of a message about option --name: the option, or the setting it sets
    (--sampling-dropout: sampling_dropout), or one of `more`."""
    return (f"--{name}", name.replace("-", "_"), *more)


# ---------------------------------------------------------------------------------------------
# Small inputs (numpy and soundfile only: the tree under test is never imported here)

FPS = 20
WAV_RATE = 22050
FIXTURE_MUSIC = {"BR": ("mBR0", "mBR1"), "PO": ("mPO0", "mPO1"), "HO": ("mHO4", "mHO5")}


class Exploit:
    """Pickles as a call of os.system that creates `marker`: that file exists only if loading ran code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(self.marker)}",)


def exploit_bytes(marker) -> bytes:
    return pickle.dumps(Exploit(marker), protocol=2)


def music_tempo(music_id: str) -> float:
    index = int(music_id[3:])
    return float(110 + 5 * index) if music_id[1:3] == "HO" else float(80 + 10 * index)


def click_track(bpm: float, seconds: float = 8.0, rate: int = WAV_RATE, pitch_hz: float = 1000.0) -> np.ndarray:
    """Decaying sine clicks on every beat from t = 0, float32 mono."""
    samples = np.zeros(int(round(seconds * rate)), dtype=np.float32)
    click_len = int(0.03 * rate)
    t = np.arange(click_len) / rate
    click = 0.8 * np.sin(2 * np.pi * pitch_hz * t) * np.exp(-t / 0.008)
    for beat_time in np.arange(0.0, seconds, 60.0 / bpm):
        start = int(round(beat_time * rate))
        end = min(start + click_len, len(samples))
        samples[start:end] += click[: end - start]
    return samples


def write_wav(path, samples, rate=WAV_RATE, subtype="PCM_16"):
    import soundfile

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    soundfile.write(path, samples, rate, subtype=subtype)
    return path


def song(path, seconds=8.0, bpm=100.0, **kwargs):
    return write_wav(path, click_track(bpm, seconds), **kwargs)


# The harness imports no rd_jax (rd_jax.skeleton has the same Rodrigues, tests/aist_fixture.py the
# same beat-resting motion): its fixtures are the same bytes whichever tree it tests, old or new.
def axis_angle_to_matrix(vectors: np.ndarray) -> np.ndarray:
    """(..., 3) axis-angle -> (..., 3, 3) rotation matrices (Rodrigues)."""
    angle = np.linalg.norm(vectors, axis=-1, keepdims=True)
    axis = vectors / np.maximum(angle, 1e-12)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(vectors.shape[:-1] + (3, 3))
    angle = angle[..., None]
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def frames_219(frames=60, seed=0) -> np.ndarray:
    """(frames, 219) 20 fps frame vectors: root position, then 24 rotation matrices row-major."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    root = np.stack([0.2 * np.sin(t), 0.9 + 0.02 * np.sin(4 * t), 0.2 * np.cos(t)], -1)
    angles = 0.15 * np.sin(t[:, None, None] * rng.uniform(1, 3, (1, 24, 3)) + rng.uniform(0, 6, (1, 24, 3)))
    return np.concatenate([root, axis_angle_to_matrix(angles).reshape(frames, 216)], -1).astype(np.float32)


def smooth_poses(rng, frames, bpm, fps=60):
    """Smooth SMPL motion (axis-angle (N, 72), translation (N, 3)) that rests on every beat."""
    beat_frames = np.arange(0.0, frames + fps, fps * 60.0 / bpm)
    keys = len(beat_frames)
    key_poses = rng.normal(0.0, 0.25, size=(keys, 72))
    key_poses[:, :3] = np.stack([np.zeros(keys), rng.uniform(-0.6, 0.6, keys), np.zeros(keys)], -1)
    key_trans = np.cumsum(rng.normal(0.0, 0.05, size=(keys, 3)) * [1, 0, 1], axis=0) + [0, 0.95, 0]
    t = np.arange(frames, dtype=np.float64)
    segment = np.clip(np.searchsorted(beat_frames, t, side="right") - 1, 0, keys - 2)
    phase = (t - beat_frames[segment]) / (beat_frames[segment + 1] - beat_frames[segment])
    ease = (0.5 - 0.5 * np.cos(np.pi * phase))[:, None]
    poses = key_poses[segment] * (1 - ease) + key_poses[segment + 1] * ease
    trans = key_trans[segment] * (1 - ease) + key_trans[segment + 1] * ease
    return poses.astype(np.float32), trans.astype(np.float32)


def write_motion_pkl(path, poses, trans, scaling=90.0, **extra):
    """An AIST++ motion pickle (60 fps; smpl_trans stored times smpl_scaling)."""
    record = {"smpl_poses": poses, "smpl_trans": (np.asarray(trans) * scaling).astype(np.float32),
              "smpl_scaling": np.array([scaling], np.float32), "smpl_loss": np.float32(0.0), **extra}
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as handle:
        pickle.dump(record, handle, protocol=4)
    return path


def aist_pkl(path, seconds=3.0, seed=0, bpm=100.0):
    poses, trans = smooth_poses(np.random.default_rng(seed), int(round(seconds * 60)), bpm)
    return write_motion_pkl(path, poses, trans)


def joints(frames=460, seed=0) -> np.ndarray:
    """(frames, 24, 3) joint positions: a fixed skeleton swaying and stepping, different per seed."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / FPS
    skeleton = np.random.default_rng(1234).normal(0, 0.3, (24, 3)) * [1, 2, 1] + [0, 0.9, 0]
    sway = 0.05 * np.sin(t[:, None, None] * rng.uniform(2, 8, (1, 24, 3)) + rng.uniform(0, 6, (1, 24, 3)))
    root = np.stack([0.3 * np.sin(0.5 * t + seed), 0 * t, 0.3 * np.cos(0.5 * t + seed)], -1)[:, None]
    return (skeleton[None] + sway + root).astype(np.float32)


AIST_NAME = "g{g}_sBM_cAll_d{d:02d}_m{g}{m}_ch{c:02d}"


def write_joints_dir(folder, count, frames=460, seed=0):
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    genres = ("BR", "PO", "HO", "JB")
    for i in range(count):
        genre = genres[i % len(genres)]
        name = AIST_NAME.format(g=genre, d=i % 30 + 1, m=i % 2 + (4 if genre == "HO" else 0), c=i + 1)
        np.save(folder / f"{name}.npy", joints(frames, seed + i))
    return folder


def build_aist_tree(root):
    """A synthetic AIST++ tree (as tests/aist_fixture.py): 19 dances of 3 genres, 6 songs of 8 s."""
    root = pathlib.Path(root)
    aist_dir, music_dir = root / "aist", root / "music"
    rng = np.random.default_rng(0)
    splits = {"train": [], "val": [], "test": []}
    dancer = 0

    def add(genre, music_id, choreography, seconds, split):
        nonlocal dancer
        name = f"g{genre}_sBM_cAll_d{dancer % 30 + 1:02d}_{music_id}_ch{choreography:02d}"
        dancer += 1
        poses, trans = smooth_poses(rng, int(round(seconds * 60)), music_tempo(music_id))
        write_motion_pkl(aist_dir / "motions" / f"{name}.pkl", poses, trans, float(rng.uniform(85, 95)))
        splits[split].append(name)
        return name

    for g_index, (genre, music_ids) in enumerate(FIXTURE_MUSIC.items()):
        for position, music_id in enumerate(music_ids):
            write_wav(music_dir / f"{music_id}.wav", click_track(music_tempo(music_id),
                                                                pitch_hz=600.0 + 400.0 * g_index + 150.0 * position))
            for choreography in (1, 2):
                add(genre, music_id, choreography, rng.uniform(4.5, 6.5), "train")
            add(genre, music_id, 3, rng.uniform(4.5, 6.5), "val" if position == 0 else "test")
    ignored = add("BR", "mBR1", 4, 5.0, "train")
    add("PO", "mPO1", 5, 2.0, "train")
    (aist_dir / "splits").mkdir(parents=True, exist_ok=True)
    for split, names in splits.items():
        (aist_dir / "splits" / f"crossmodal_{split}.txt").write_text("".join(f"{n}\n" for n in names))
    (aist_dir / "ignore_list.txt").write_text(f"{ignored} \n")


# ---------------------------------------------------------------------------------------------
# Per-case context: paths the argv and snippets name

@dataclasses.dataclass
class Context:
    dir: pathlib.Path
    fixtures: dict  # name -> path (str)

    @property
    def paths(self) -> dict:
        return {"d": str(self.dir), **self.fixtures}

    def __truediv__(self, name):
        return self.dir / name

    def copy_fixture(self, name, to):
        shutil.copytree(self.fixtures[name], self.dir / to, symlinks=True)
        return self.dir / to


def truncate(path, keep=0.5):
    path = pathlib.Path(path)
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * keep) if isinstance(keep, float) else keep])
    return path


def npy(name, array=None, **save):
    """setup writing `array` (default: valid 219-D frames) to <case>/<name>."""
    def write(ctx):
        np.save(ctx / name, frames_219() if array is None else array(), **save)
    return write


def text(name, content="not what it should be\n"):
    def write(ctx):
        path = ctx / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return write


def steps(*setups):
    def run(ctx):
        for setup in setups:
            setup(ctx)
    return run


def mkdir(*names):
    def make(ctx):
        for name in names:
            (ctx / name).mkdir(parents=True, exist_ok=True)
    return make


def malicious(name):
    def write(ctx):
        (ctx / name).write_bytes(exploit_bytes(ctx / "MARKER"))
    return write


def damaged_ckpt(kind):
    """setup: <case>/ckpt, a copy of the bundled model with its largest params chunk (or its
    params/_METADATA, or config.json, ...) damaged."""
    def damage(ctx):
        workdir = ctx.copy_fixture("ckpt", "ckpt")
        (step,) = [p for p in (workdir / "checkpoints").iterdir() if p.name.isdigit()]
        if kind == "chunk":
            target = max((p for p in (step / "params").rglob("*") if p.is_file() and p.parent.name == "d"),
                         key=lambda p: p.stat().st_size)
            truncate(target, 100)
        elif kind == "metadata":
            truncate(step / "params" / "_METADATA")
        elif kind == "no_checkpoints":
            shutil.rmtree(workdir / "checkpoints")
            (workdir / "checkpoints").mkdir()
        elif kind == "no_config":
            (workdir / "config.json").unlink()
        elif kind == "config_garbage":
            (workdir / "config.json").write_text("{not json")
        elif kind == "config_wrong":
            config = json.loads((workdir / "config.json").read_text())
            config["model"]["model_dim"] = 48
            (workdir / "config.json").write_text(json.dumps(config))
        elif kind == "no_seeds":
            (workdir / "style_seeds.npz").unlink()
        elif kind == "seeds_garbage":
            (workdir / "style_seeds.npz").write_bytes(b"PK\x03\x04garbage")
        elif kind == "params_gone":
            shutil.rmtree(step / "params")
        else:
            raise ValueError(kind)
    return damage


# --- checks: None when the outcome is right, else what is wrong

def no_marker(ctx, result):
    return "the malicious pickle ran: MARKER was created" if (ctx / "MARKER").exists() else None


def exists(*patterns):
    def check(ctx, result):
        missing = [p for p in patterns if not list(ctx.dir.glob(p))]
        return f"expected output missing: {', '.join(missing)}" if missing else None
    return check


def absent(*patterns):
    def check(ctx, result):
        there = [str(m.relative_to(ctx.dir)) for p in patterns for m in ctx.dir.glob(p)]
        return f"should not exist: {', '.join(there)}" if there else None
    return check


def all_of(*checks):
    def check(ctx, result):
        for one in checks:
            problem = one(ctx, result)
            if problem:
                return problem
        return None
    return check


def stdout_has(*words):
    def check(ctx, result):
        missing = [w for w in words if w not in result["stdout"]]
        return f"stdout lacks {missing}" if missing else None
    return check


def finite_npy(pattern):
    def check(ctx, result):
        found = list(ctx.dir.glob(pattern))
        if not found:
            return f"expected output missing: {pattern}"
        for path in found:
            if not np.isfinite(np.load(path)).all():
                return f"{path.name} holds NaN or infinite values"
        return None
    return check


# ---------------------------------------------------------------------------------------------
# The cases

WAV = "{aist_music}/mBR0.wav"
CKPT = "{ckpt}"
GEN = f"generate --checkpoint {CKPT} --music {WAV} --seconds 3 --formats npy --out {{d}}/out"
GEN_NEEDS = ("aist", "ckpt")
NO_OUT = absent("out/*")  # refused before writing anything

# --- the entry point
cli("top_no_command", "no command at all", "", keys=["command"], cheap=True)
cli("top_unknown_command", "an unknown command", "dance-please", keys=["dance-please"], cheap=True)
cli("top_command_typo", "a misspelt command", "generat --help", keys=["generat"], cheap=True)
cli("top_help", "--help lists the commands", "--help", expect="run", cheap=True,
    check=stdout_has("generate", "preprocess", "train"))
cli("top_command_help", "every command's --help", "generate --help", expect="run", cheap=True,
    check=stdout_has("--checkpoint"))
cli("top_unknown_flag", "an option no command has", "convert --frobnicate a.npy b.npy", keys=["--frobnicate"],
    cheap=True)

# --- synthdance
SYN = "synthdance --styles 1 --minutes 0.1"
cli("synthdance_no_out", "--out missing", "synthdance", keys=["--out"], cheap=True)
for value in ("0", "11", "-1"):
    cli(f"synthdance_styles_{value}", f"--styles {value} (1..10)", f"synthdance --out {{d}}/w --styles {value}",
        keys=[flag("styles"), value], cheap=True, check=absent("w"))
cli("synthdance_styles_str", "--styles two", "synthdance --out {d}/w --styles two", keys=["--styles", "two"],
    cheap=True)
for value in ("0", "-1", "nan", "inf", "1e9"):
    cli(f"synthdance_minutes_{value}", f"--minutes {value}", f"synthdance --out {{d}}/w --minutes {value}",
        keys=[flag("minutes")], cheap=True, timeout=60, check=absent("w", ".w*"))
cli("synthdance_minutes_str", "--minutes a lot", "synthdance --out {d}/w --minutes lots", keys=["--minutes", "lots"],
    cheap=True)
cli("synthdance_seed_negative", "--seed -1", "synthdance --out {d}/w --styles 1 --minutes 0.1 --seed -1",
    expect="either", keys=[flag("seed")], cheap=True)
cli("synthdance_seed_str", "--seed abc", "synthdance --out {d}/w --seed abc", keys=["--seed", "abc"], cheap=True)
cli("synthdance_out_is_file", "--out names a file", f"{SYN} --out {{d}}/afile", keys=["afile"],
    setup=text("afile"), cheap=True)
cli("synthdance_out_under_file", "--out below a file", f"{SYN} --out {{d}}/afile/w", keys=["afile"],
    setup=text("afile"), cheap=True)
cli("synthdance_out_unwritable", "--out in /proc", f"{SYN} --out /proc/rd_misuse_w", keys=["/proc/rd_misuse_w"],
    cheap=True)
cli("synthdance_out_nonempty", "--out holds someone's files", f"{SYN} --out {{d}}/w",
    keys=["--overwrite"], setup=text("w/precious.txt"), check=exists("w/precious.txt"), cheap=True)
cli("synthdance_small_world", "a 6-second world of one style", f"{SYN} --out {{d}}/w", expect="run",
    check=exists("w/aist/motions/*.pkl", "w/music/*.wav", "w/aist/splits/*.txt"), cheap=True)
cli("synthdance_overwrite", "--overwrite replaces a non-empty folder", f"{SYN} --out {{d}}/w --overwrite",
    expect="run", setup=text("w/old.txt"), check=all_of(exists("w/aist/motions/*.pkl"), absent("w/old.txt")),
    cheap=True)
cli("synthdance_sigint", "Ctrl-C while the world is written: 130, nothing left",
    "synthdance --out {d}/world --minutes 60", expect="signal", keys=["interrupted"],
    signal=Signal(signal.SIGINT, globs=(".world*/music/*.wav", "world/music/*.wav")), check=absent("world", ".world*"))
cli("synthdance_sigterm", "SIGTERM while the world is written: 143, nothing left",
    "synthdance --out {d}/world --minutes 60", expect="signal", keys=["terminated"],
    signal=Signal(signal.SIGTERM, globs=(".world*/music/*.wav", "world/music/*.wav")), check=absent("world", ".world*"))

# --- convert
PKL = aist_pkl
cli("convert_missing_input", "input file missing", "convert {d}/nosuch.pkl {d}/out.npy", keys=["nosuch.pkl"],
    cheap=True)
cli("convert_input_dir", "input is a directory", "convert {d}/adir {d}/out.npy", keys=["adir"],
    setup=mkdir("adir"), cheap=True)
cli("convert_input_txt", "input of an unknown kind", "convert {d}/in.txt {d}/out.npy", keys=["in.txt"],
    setup=text("in.txt"), cheap=True)
cli("convert_output_suffix", "output of an unknown kind", "convert {d}/in.pkl {d}/out.xyz", keys=["out.xyz"],
    setup=lambda ctx: PKL(ctx / "in.pkl"), cheap=True, check=absent("out.xyz"))
cli("convert_output_dir_missing", "output in a folder that does not exist", "convert {d}/in.pkl {d}/no/such/out.npy",
    expect="either", keys=["no/such"], setup=lambda ctx: PKL(ctx / "in.pkl"), cheap=True)
cli("convert_output_unwritable", "output in /proc", "convert {d}/in.pkl /proc/rd_misuse.npy",
    keys=["/proc/rd_misuse.npy"], setup=lambda ctx: PKL(ctx / "in.pkl"), cheap=True)
cli("convert_output_is_dir_no_to", "output an existing folder without --to", "convert {d}/in.pkl {d}/adir",
    expect="either", keys=["adir"], setup=steps(lambda ctx: PKL(ctx / "in.pkl"), mkdir("adir")), cheap=True)
cli("convert_to_dir", "--to npy into an existing folder", "convert {d}/in.pkl {d}/adir --to npy", expect="run",
    setup=steps(lambda ctx: PKL(ctx / "in.pkl"), mkdir("adir")), check=finite_npy("adir/in*.npy"), cheap=True)
cli("convert_to_bogus", "--to bogus", "convert {d}/in.pkl {d}/out.npy --to bogus", keys=["--to", "bogus"],
    cheap=True, setup=lambda ctx: PKL(ctx / "in.pkl"))
cli("convert_pkl_to_npy", "a valid AIST++ pkl to 219-D npy", "convert {d}/in.pkl {d}/out.npy", expect="run",
    setup=lambda ctx: PKL(ctx / "in.pkl"), check=finite_npy("out.npy"), cheap=True)
cli("convert_pkl_to_joints", "a valid AIST++ pkl to joints", "convert {d}/in.pkl {d}/out.joints.npy", expect="run",
    setup=lambda ctx: PKL(ctx / "in.pkl"), check=finite_npy("out.joints.npy"), cheap=True)
cli("convert_npy_to_pkl", "valid 219-D frames to pkl", "convert {d}/in.npy {d}/out.pkl", expect="run",
    setup=npy("in.npy"), check=exists("out.pkl"), cheap=True)
cli("convert_npy_221_to_pkl", "valid 221-D frames (with contacts) to pkl", "convert {d}/in.npy {d}/out.pkl",
    expect="run", setup=npy("in.npy", lambda: np.concatenate([frames_219(), np.zeros((60, 2), np.float32)], 1)),
    check=exists("out.pkl"), cheap=True)
cli("convert_same_path", "output = input", "convert {d}/in.npy {d}/in.npy", expect="either", keys=["in.npy"],
    setup=npy("in.npy"), check=finite_npy("in.npy"), cheap=True)
for tag, array, keys in (
        ("shape_100", lambda: np.zeros((30, 100), np.float32), ["in.npy", "100"]),
        ("1d", lambda: np.zeros(219, np.float32), ["in.npy"]),
        ("3d", lambda: np.zeros((2, 30, 219), np.float32), ["in.npy"]),
        ("empty", lambda: np.zeros((0, 219), np.float32), ["in.npy"]),
        ("nan", lambda: np.where(np.arange(219) == 5, np.nan, frames_219()), ["in.npy", ("nan", "finite")]),
        ("inf", lambda: np.where(np.arange(219) == 0, np.inf, frames_219()), ["in.npy", ("inf", "finite")]),
        ("complex", lambda: frames_219() * (1 + 1j), ["in.npy", "complex"]),
        ("ones", lambda: np.ones((30, 219)), ["in.npy", "rotation"]),
        ("zeros", lambda: np.zeros((30, 219)), ["in.npy", "rotation"]),
        ("one_bad_frame", lambda: np.where((np.arange(60)[:, None] == 7) & (np.arange(219) >= 3), 2 * frames_219(),
                                           frames_219()), ["in.npy", "rotation"]),
        ("strings", lambda: np.full((30, 219), "x"), ["in.npy"]),
        ("bool", lambda: np.ones((30, 219), bool), ["in.npy"])):
    cli(f"convert_npy_{tag}", f"a 219-D npy that is {tag.replace('_', ' ')}", "convert {d}/in.npy {d}/out.pkl",
        keys=keys, setup=npy("in.npy", array), check=absent("out.pkl", ".out*"), cheap=True)
cli("convert_npy_object_exploit", "an object npy holding a malicious pickle", "convert {d}/in.npy {d}/out.pkl",
    keys=["in.npy"], setup=lambda ctx: np.save(ctx / "in.npy", np.array([Exploit(ctx / "MARKER")], dtype=object),
                                               allow_pickle=True),
    check=all_of(no_marker, absent("out.pkl")), cheap=True)
cli("convert_npy_truncated", "a truncated npy", "convert {d}/in.npy {d}/out.pkl", keys=["in.npy"],
    setup=steps(npy("in.npy"), lambda ctx: truncate(ctx / "in.npy")), check=absent("out.pkl"), cheap=True)
cli("convert_npy_garbage", "a text file named .npy", "convert {d}/in.npy {d}/out.pkl", keys=["in.npy"],
    setup=text("in.npy"), cheap=True)
cli("convert_npy_joints_to_pkl", "joints (no rotations) to pkl", "convert {d}/in.npy {d}/out.pkl",
    keys=["in.npy"], setup=npy("in.npy", lambda: joints(60)), check=absent("out.pkl"), cheap=True)
cli("convert_npy_short", "a 3-frame clip", "convert {d}/in.npy {d}/out.pkl", expect="either", keys=["in.npy"],
    setup=npy("in.npy", lambda: frames_219(3)), cheap=True)
cli("convert_pkl_malicious", "a malicious pickle never runs", "convert {d}/in.pkl {d}/out.npy", keys=["in.pkl"],
    setup=malicious("in.pkl"), check=all_of(no_marker, absent("out.npy")), cheap=True)
cli("convert_pkl_truncated", "a truncated pkl", "convert {d}/in.pkl {d}/out.npy", keys=["in.pkl"],
    setup=steps(lambda ctx: PKL(ctx / "in.pkl"), lambda ctx: truncate(ctx / "in.pkl")), check=absent("out.npy"),
    cheap=True)
cli("convert_pkl_garbage", "a text file named .pkl", "convert {d}/in.pkl {d}/out.npy", keys=["in.pkl"],
    setup=text("in.pkl"), cheap=True)
cli("convert_pkl_empty_file", "an empty .pkl", "convert {d}/in.pkl {d}/out.npy", keys=["in.pkl"],
    setup=text("in.pkl", b""), cheap=True)


def pkl_setup(**record):
    def write(ctx):
        poses, trans = smooth_poses(np.random.default_rng(0), 120, 100.0)
        data = {"smpl_poses": poses, "smpl_trans": trans * 90, "smpl_scaling": np.array([90.0], np.float32)}
        data.update({k: v(poses, trans) if callable(v) else v for k, v in record.items()})
        data = {k: v for k, v in data.items() if v is not None}
        with open(ctx / "in.pkl", "wb") as handle:
            pickle.dump(data, handle)
    return write


for tag, record, keys in (
        ("no_poses", dict(smpl_poses=None), ["in.pkl", "smpl_poses"]),
        ("no_trans", dict(smpl_trans=None), ["in.pkl", "smpl_trans"]),
        ("poses_50", dict(smpl_poses=lambda p, t: p[:, :50]), ["in.pkl", "smpl_poses"]),
        ("trans_mismatch", dict(smpl_trans=lambda p, t: t[:10]), ["in.pkl", "smpl_trans"]),
        ("poses_nan", dict(smpl_poses=lambda p, t: np.where(np.arange(72) == 4, np.nan, p)),
         ["in.pkl", ("nan", "finite")]),
        ("poses_complex", dict(smpl_poses=lambda p, t: p * (1 + 1j)), ["in.pkl", "complex"]),
        ("zero_frames", dict(smpl_poses=lambda p, t: p[:0], smpl_trans=lambda p, t: t[:0]), ["in.pkl"]),
        ("scaling_zero", dict(smpl_scaling=np.array([0.0])), ["in.pkl", "scaling"]),
        ("scaling_nan", dict(smpl_scaling=np.array([np.nan])), ["in.pkl", "scaling"])):
    cli(f"convert_pkl_{tag}", f"an AIST++ pkl with {tag.replace('_', ' ')}", "convert {d}/in.pkl {d}/out.npy",
        keys=keys, setup=pkl_setup(**record), check=absent("out.npy"), cheap=True)
cli("convert_pkl_not_dict", "a pkl holding a list", "convert {d}/in.pkl {d}/out.npy", keys=["in.pkl"],
    setup=lambda ctx: (ctx / "in.pkl").write_bytes(pickle.dumps([1, 2, 3])), cheap=True)
for value in ("0", "-20", "7", "nan", "120", "abc"):
    cli(f"convert_fps_{value}", f"--fps {value} (a divisor of 60)", f"convert {{d}}/in.pkl {{d}}/out.npy --fps {value}",
        keys=[flag("fps")], setup=lambda ctx: PKL(ctx / "in.pkl"), check=absent("out.npy"), cheap=True)
cli("convert_fps_60", "--fps 60 keeps AIST++'s rate", "convert {d}/in.pkl {d}/out.joints.npy --fps 60",
    expect="run", setup=lambda ctx: PKL(ctx / "in.pkl"), check=finite_npy("out.joints.npy"), cheap=True)

# --- preprocess
PRE = "preprocess --aist {aist} --music {aist_music} --workers 1"
cli("preprocess_no_args", "no arguments", "preprocess", keys=["--aist"], cheap=True)
cli("preprocess_aist_missing", "--aist does not exist", f"preprocess --aist {{d}}/nosuch --music {{aist_music}} "
    "--out {d}/cache --workers 1", keys=["nosuch"], needs=("aist",), check=absent("cache"))
cli("preprocess_aist_is_file", "--aist names a file", f"preprocess --aist {{d}}/afile --music {{aist_music}} "
    "--out {d}/cache --workers 1", keys=["afile"], setup=text("afile"), needs=("aist",))
cli("preprocess_aist_empty", "--aist an empty folder", "preprocess --aist {d}/empty --music {aist_music} "
    "--out {d}/cache --workers 1", keys=[("motions", "empty")], setup=mkdir("empty"), needs=("aist",))
cli("preprocess_aist_no_splits", "--aist without splits/", "preprocess --aist {d}/aist --music {aist_music} "
    "--out {d}/cache --workers 1", keys=["splits"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist", "aist"), shutil.rmtree(ctx / "aist/splits")))
cli("preprocess_music_missing", "--music does not exist", "preprocess --aist {aist} --music {d}/nosuch "
    "--out {d}/cache --workers 1", keys=["nosuch"], needs=("aist",))
cli("preprocess_music_is_file", "--music names a file", "preprocess --aist {aist} --music {d}/afile "
    "--out {d}/cache --workers 1", keys=["afile"], setup=text("afile"), needs=("aist",))
cli("preprocess_music_empty", "--music an empty folder", "preprocess --aist {aist} --music {d}/empty "
    "--out {d}/cache --workers 1", keys=[("mBR0", "mPO0", "mHO4", "empty", "music")], setup=mkdir("empty"),
    needs=("aist",))
cli("preprocess_music_one_missing", "one song of the tree missing", "preprocess --aist {aist} --music {d}/music "
    "--out {d}/cache --workers 1", expect="warn", keys=[("mHO5", "no music", "missing music")], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist_music", "music"), (ctx / "music/mHO5.wav").unlink()))
cli("preprocess_music_truncated", "a truncated wav in --music", "preprocess --aist {aist} --music {d}/music "
    "--out {d}/cache --workers 1", keys=["mPO0"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist_music", "music"), truncate(ctx / "music/mPO0.wav", 30)))
cli("preprocess_music_silent", "a silent song in --music", "preprocess --aist {aist} --music {d}/music "
    "--out {d}/cache --workers 1", expect="warn", keys=["mPO0"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist_music", "music"),
                       write_wav(ctx / "music/mPO0.wav", np.zeros(8 * WAV_RATE))))
cli("preprocess_motion_garbage", "a motion pkl that is text", "preprocess --aist {d}/aist --music {aist_music} "
    "--out {d}/cache --workers 1", keys=["gBR_sBM_cAll_d01_mBR0_ch01"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist", "aist"),
                       (ctx / "aist/motions/gBR_sBM_cAll_d01_mBR0_ch01.pkl").write_text("garbage")))
cli("preprocess_motion_malicious", "a malicious motion pkl never runs", "preprocess --aist {d}/aist --music "
    "{aist_music} --out {d}/cache --workers 1", keys=["gBR_sBM_cAll_d01_mBR0_ch01"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist", "aist"),
                       (ctx / "aist/motions/gBR_sBM_cAll_d01_mBR0_ch01.pkl").write_bytes(
                           exploit_bytes(ctx / "MARKER"))),
    check=no_marker)
cli("preprocess_motion_nan", "a motion pkl with NaN poses", "preprocess --aist {d}/aist --music {aist_music} "
    "--out {d}/cache --workers 1", keys=["gBR_sBM_cAll_d01_mBR0_ch01"], needs=("aist",),
    setup=lambda ctx: (ctx.copy_fixture("aist", "aist"), write_motion_pkl(
        ctx / "aist/motions/gBR_sBM_cAll_d01_mBR0_ch01.pkl", np.full((300, 72), np.nan, np.float32),
        np.zeros((300, 3)))))
for option, value in (("workers", "0"), ("workers", "-1"), ("workers", "abc"), ("contact-threshold", "-1"),
                    ("contact-threshold", "nan"), ("contact-threshold", "inf"), ("contact-threshold", "0"),
                    ("beat-source", "bogus")):
    cli(f"preprocess_{option.replace('-', '_')}_{value}", f"--{option} {value}",
        f"preprocess --aist {{aist}} --music {{aist_music}} --out {{d}}/cache --{option} {value}",
        keys=[flag(option)], needs=("aist",), check=absent("cache"), timeout=120)
cli("preprocess_out_is_file", "--out names a file", f"{PRE} --out {{d}}/afile", keys=["afile"],
    setup=text("afile"), needs=("aist",))
cli("preprocess_out_unwritable", "--out in /proc", f"{PRE} --out /proc/rd_misuse_cache",
    keys=["/proc/rd_misuse_cache"], needs=("aist",))
cli("preprocess_workers_1000", "--workers 1000 on 2 cores", "preprocess --aist {aist} --music {aist_music} "
    "--out {d}/cache --workers 1000", expect="either", keys=["--workers"], needs=("aist",), timeout=300,
    check=exists("cache/*"))
cli("preprocess_valid", "a valid tree, one worker", f"{PRE} --out {{d}}/cache", expect="run", needs=("aist",),
    check=exists("cache/*"), timeout=300)
PRE2 = "preprocess --aist {aist} --music {d}/music --out {d}/cache --workers 2"


def long_songs(ctx):
    """The fixture's six songs at 120 s each: work long enough to be interrupted in."""
    for name in os.listdir(ctx.fixtures["aist_music"]):
        if name.endswith(".wav"):
            song(ctx / "music" / name, seconds=120.0, bpm=music_tempo(name[:-4]))


cli("preprocess_ctrl_c_workers", "Ctrl-C (to the process group) during --workers 2: one line, 130",
    PRE2, expect="signal", keys=["interrupted"], needs=("aist",), setup=long_songs,
    signal=Signal(signal.SIGINT, children=3, delay=60, after=2.0, group=True),
    check=lambda ctx, r: "KeyboardInterrupt printed" if "KeyboardInterrupt" in r["stderr"] else None)
cli("preprocess_sigterm_workers", "SIGTERM to the main process during --workers 2: one line, 143",
    PRE2, expect="signal", keys=["terminated"], needs=("aist",), setup=long_songs,
    signal=Signal(signal.SIGTERM, children=3, delay=60, after=2.0))

# --- train
TRAIN = "train --config tiny --data {cache} --workdir {d}/run --steps 1"
TRAIN_NEEDS = ("cache",)
cli("train_no_args", "no arguments", "train", keys=["--config"], cheap=True)
cli("train_config_unknown", "--config bogus", "train --config bogus --data {cache} --workdir {d}/run",
    keys=["bogus"], needs=TRAIN_NEEDS, check=absent("run"))
cli("train_data_missing", "--data does not exist", "train --config tiny --data {d}/nosuch --workdir {d}/run",
    keys=["nosuch"], check=absent("run"))
cli("train_data_empty", "--data an empty folder", "train --config tiny --data {d}/empty --workdir {d}/run",
    keys=["empty"], setup=mkdir("empty"), check=absent("run"))
cli("train_data_is_file", "--data names a file", "train --config tiny --data {d}/afile --workdir {d}/run",
    keys=["afile"], setup=text("afile"), check=absent("run"))
cli("train_data_is_aist_tree", "--data an AIST++ tree, not a cache", "train --config tiny --data {aist} "
    "--workdir {d}/run", keys=["preprocess"], needs=("aist",), check=absent("run"))
cli("train_data_damaged", "a cache with a truncated file", "train --config tiny --data {d}/cache --workdir "
    "{d}/run --steps 1", keys=["cache"], needs=TRAIN_NEEDS,
    setup=lambda ctx: (ctx.copy_fixture("cache", "cache"),
                       truncate(max((p for p in (ctx / "cache").rglob("*") if p.is_file()),
                                    key=lambda p: p.stat().st_size))))
for value in ("0", "-5", "abc", "1.5"):
    cli(f"train_steps_{value}", f"--steps {value}", f"train --config tiny --data {{cache}} --workdir {{d}}/run "
        f"--steps {value}", keys=[flag("steps")], needs=TRAIN_NEEDS, check=absent("run/checkpoints/*"))
for tag, item, keys in (
        ("no_equals", "batch_size", ["batch_size"]),
        ("empty_key", "=3", ["--set"]),
        ("unknown", "nosuch=1", ["nosuch"]),
        ("unknown_nested", "model.nosuch=1", ["nosuch"]),
        ("group", "model=3", ["model"]),
        ("lr_negative", "learning_rate=-1", ["learning_rate"]),
        ("lr_zero", "learning_rate=0", ["learning_rate"]),
        ("lr_nan", "learning_rate=nan", ["learning_rate"]),
        ("lr_inf", "learning_rate=inf", ["learning_rate"]),
        ("lr_str", "learning_rate=fast", ["learning_rate"]),
        ("batch_zero", "batch_size=0", ["batch_size"]),
        ("batch_negative", "batch_size=-4", ["batch_size"]),
        ("batch_float", "batch_size=2.5", ["batch_size"]),
        ("dropout_1.5", "model.dropout=1.5", ["dropout"]),
        ("dropout_negative", "model.dropout=-0.1", ["dropout"]),
        ("heads_zero", "model.num_heads=0", ["num_heads"]),
        ("dim_indivisible", "model.model_dim=63", [("model_dim", "num_heads")]),
        ("fusion_bogus", "model.fusion=bogus", ["fusion"]),
        ("paired_maybe", "data.paired=maybe", ["paired"]),
        ("lr_decay_negative", "lr_decay=-1", ["lr_decay"]),
        ("boundaries_str", "lr_boundaries=soon", ["lr_boundaries"]),
        ("seed_str", "seed=abc", ["seed"]),
        ("history_zero", "data.history_frames=0", ["history_frames"]),
        ("validation_split_unknown", "data.validation_split=nosuch", [("nosuch", "validation_split")]),
        ("self_fed_negative", "objective.self_fed_steps=-1", ["self_fed_steps"]),
        ("upright_negative", "rollout.upright=-5", ["upright"]),
        ("steps_zero", "steps=0", ["steps"])):
    cli(f"train_set_{tag}", f"--set {item}", f"{TRAIN} --set {item}", keys=keys, needs=TRAIN_NEEDS, timeout=300,
        check=absent("run/checkpoints/*"))
cli("train_set_batch_1000", "--set batch_size=1000 on 14 training dances is said", f"{TRAIN} --set batch_size=1000",
    expect="warn", keys=["batch_size"], needs=TRAIN_NEEDS, timeout=400)
cli("train_workdir_is_file", "--workdir names a file", "train --config tiny --data {cache} --workdir {d}/afile",
    keys=["afile"], setup=text("afile"), needs=TRAIN_NEEDS)
cli("train_workdir_unwritable", "--workdir in /proc", "train --config tiny --data {cache} --workdir /proc/rd_run",
    keys=["/proc/rd_run"], needs=TRAIN_NEEDS)
cli("train_workdir_other_model", "--workdir of another model's run (the bundled one)",
    "train --config tiny --data {cache} --workdir {d}/ckpt --steps 1", expect="either", keys=["config"],
    needs=TRAIN_NEEDS + ("ckpt",), setup=lambda ctx: ctx.copy_fixture("ckpt", "ckpt"), timeout=300)
cli("train_init_from_missing", "--init-from does not exist", f"{TRAIN} --init-from {{d}}/nosuch", keys=["nosuch"],
    needs=TRAIN_NEEDS)
cli("train_init_from_empty", "--init-from a folder with no checkpoint", f"{TRAIN} --init-from {{d}}/empty",
    keys=["empty"], setup=mkdir("empty"), needs=TRAIN_NEEDS)
cli("train_init_from_bundled", "--init-from the bundled model (fine-tuning)", f"{TRAIN} --init-from {{ckpt}}",
    expect="either", keys=["init"], needs=TRAIN_NEEDS + ("ckpt",), timeout=400, check=exists("run/checkpoints/*"))
cli("train_valid", "two steps of the tiny preset", "train --config tiny --data {cache} --workdir {d}/run "
    "--steps 2 --set checkpoint_every=2 --set eval_every=2 --set log_every=1", expect="run", needs=TRAIN_NEEDS,
    timeout=400, check=exists("run/config.json", "run/checkpoints/*"))
TRAIN_BUSY = ("run/config.json", "run/*")
cli("train_sigint", "Ctrl-C while training: 130", "train --config tiny --data {cache} --workdir {d}/run --steps 1000",
    expect="signal", keys=["interrupted"], needs=TRAIN_NEEDS, timeout=300,
    signal=Signal(signal.SIGINT, globs=TRAIN_BUSY, delay=40, after=3.0))
cli("train_sigterm", "SIGTERM while training: 143", "train --config tiny --data {cache} --workdir {d}/run "
    "--steps 1000", expect="signal", keys=["terminated"], needs=TRAIN_NEEDS, timeout=300,
    signal=Signal(signal.SIGTERM, globs=TRAIN_BUSY, delay=40, after=3.0))

# --- generate: the checkpoint
cli("generate_no_args", "no arguments", "generate", keys=["--checkpoint"], cheap=True)
cli("generate_no_music", "--music missing", "generate --checkpoint {ckpt}", keys=["--music"], cheap=True,
    needs=("ckpt",))
cli("generate_checkpoint_missing", "--checkpoint does not exist", f"generate --checkpoint {{d}}/nosuch "
    f"--music {WAV} --out {{d}}/out", keys=["nosuch"], needs=("aist",), check=NO_OUT)
cli("generate_checkpoint_is_file", "--checkpoint names a file", f"generate --checkpoint {{d}}/afile "
    f"--music {WAV} --out {{d}}/out", keys=["afile"], setup=text("afile"), needs=("aist",), check=NO_OUT)
cli("generate_checkpoint_empty", "--checkpoint an empty folder", f"generate --checkpoint {{d}}/empty "
    f"--music {WAV} --out {{d}}/out", keys=["empty"], setup=mkdir("empty"), needs=("aist",), check=NO_OUT)
for kind, keys in (("chunk", ["checkpoints"]), ("metadata", ["_METADATA"]), ("no_checkpoints", ["checkpoint"]),
                   ("no_config", ["config.json"]), ("config_garbage", ["config.json"]),
                   ("config_wrong", ["checkpoint"]), ("no_seeds", ["style_seeds"]),
                   ("seeds_garbage", ["style_seeds"]), ("params_gone", ["params"])):
    cli(f"generate_ckpt_{kind}", f"a checkpoint workdir with {kind.replace('_', ' ')}",
        f"generate --checkpoint {{d}}/ckpt --music {WAV} --seconds 3 --formats npy --out {{d}}/out",
        # without config.json the checkpoint's own stored config may do
        expect={"no_seeds": "warn", "no_config": "either"}.get(kind, "error"), keys=keys, setup=damaged_ckpt(kind),
        needs=GEN_NEEDS, check=None if kind in ("no_seeds", "no_config") else NO_OUT)
for value, keys in (("999", ["999"]), ("abc", [("abc", "--step")]), ("-1", [("-1", "--step")])):
    cli(f"generate_step_{value}", f"--step {value}", f"{GEN} --step {value}", keys=keys, needs=GEN_NEEDS, check=NO_OUT)
cli("generate_step_latest", "--step latest", f"{GEN} --step latest", expect="run", needs=GEN_NEEDS,
    check=finite_npy("out/mBR0.npy"))

# --- generate: the music
GEN_M = "generate --checkpoint {ckpt} --seconds 3 --formats npy --out {d}/out --music"
cli("generate_music_missing", "a song that does not exist", f"{GEN_M} {{d}}/nosuch.wav", keys=["nosuch.wav"],
    needs=("ckpt",), check=NO_OUT)
cli("generate_music_dir", "a folder given as a song", f"{GEN_M} {{d}}/songs", keys=["songs", "directory"],
    setup=mkdir("songs"), needs=("ckpt",), check=NO_OUT)
cli("generate_music_text", "a text file named .wav", f"{GEN_M} {{d}}/mBR0.wav", keys=["mBR0.wav"],
    setup=text("mBR0.wav"), needs=("ckpt",), check=NO_OUT)
cli("generate_music_truncated", "a wav cut inside its header", f"{GEN_M} {{d}}/mBR0.wav", keys=["mBR0.wav"],
    setup=lambda ctx: truncate(song(ctx / "mBR0.wav"), 30), needs=("ckpt",), check=NO_OUT)
cli("generate_music_truncated_data", "a wav cut in its samples", f"{GEN_M} {{d}}/mBR0.wav", expect="either",
    keys=["mBR0.wav"], setup=lambda ctx: truncate(song(ctx / "mBR0.wav"), 0.5), needs=("ckpt",))
cli("generate_music_empty", "a wav of no samples", f"{GEN_M} {{d}}/mBR0.wav", keys=["mBR0.wav"],
    setup=lambda ctx: write_wav(ctx / "mBR0.wav", np.zeros(0, np.float32)), needs=("ckpt",), check=NO_OUT)
cli("generate_music_zero_bytes", "an empty file named .wav", f"{GEN_M} {{d}}/mBR0.wav", keys=["mBR0.wav"],
    setup=text("mBR0.wav", b""), needs=("ckpt",), check=NO_OUT)
cli("generate_music_silent", "8 s of silence", f"{GEN_M} {{d}}/mBR0.wav", expect="either", keys=["mBR0.wav"],
    setup=lambda ctx: write_wav(ctx / "mBR0.wav", np.zeros(8 * WAV_RATE, np.float32)), needs=("ckpt",),
    check=finite_npy("out/mBR0.npy"))
cli("generate_music_short", "a 0.5-s song, no --seconds", "generate --checkpoint {ckpt} --formats npy --out {d}/out "
    "--music {d}/mBR0.wav", expect="either", keys=["mBR0.wav"],
    setup=lambda ctx: song(ctx / "mBR0.wav", 0.5), needs=("ckpt",), check=finite_npy("out/mBR0.npy"))
cli("generate_music_stereo_44k", "a stereo 44.1 kHz float wav", f"{GEN_M} {{d}}/mBR0.wav", expect="run",
    setup=lambda ctx: write_wav(ctx / "mBR0.wav", np.repeat(click_track(100, 8, 44100)[:, None], 2, 1), 44100,
                                "FLOAT"), needs=("ckpt",), check=finite_npy("out/mBR0.npy"))
cli("generate_music_nan_samples", "a float wav holding NaN samples", f"{GEN_M} {{d}}/mBR0.wav", expect="either",
    keys=["mBR0.wav"], needs=("ckpt",), check=finite_npy("out/mBR0.npy"),
    setup=lambda ctx: write_wav(ctx / "mBR0.wav", np.where(np.arange(8 * WAV_RATE) % 1000 == 0, np.nan,
                                                           click_track(100)).astype(np.float32), subtype="FLOAT"))
cli("generate_music_loud", "a float wav at 1000x full scale", f"{GEN_M} {{d}}/mBR0.wav", expect="either",
    keys=["mBR0.wav"], needs=("ckpt",), check=finite_npy("out/mBR0.npy"),
    setup=lambda ctx: write_wav(ctx / "mBR0.wav", 1000 * click_track(100), subtype="FLOAT"))
cli("generate_music_same_name", "two songs named mBR0.wav in two folders", f"{GEN_M} {{d}}/a/mBR0.wav "
    "{d}/b/mBR0.wav", expect="either", keys=["mBR0"], needs=("ckpt",),
    setup=lambda ctx: (song(ctx / "a/mBR0.wav", bpm=90), song(ctx / "b/mBR0.wav", bpm=120)),
    check=lambda ctx, r: None if len(list((ctx / "out").glob("*.npy"))) == 2 else
    f"two songs, {len(list((ctx / 'out').glob('*.npy')))} dance files: one overwrote the other")
cli("generate_music_twice", "the same song twice", f"{GEN_M} {WAV} {WAV}", expect="either", keys=["mBR0"],
    needs=GEN_NEEDS, check=lambda ctx, r: None if len(list((ctx / "out").glob("*.npy"))) == 2 else
    f"two dances asked, {len(list((ctx / 'out').glob('*.npy')))} dance files: one overwrote the other")
cli("generate_music_mp3_named_wav", "a wav named .mp3", f"{GEN_M} {{d}}/mBR0.mp3", expect="run",
    setup=lambda ctx: (song(ctx / "x.wav"), (ctx / "x.wav").rename(ctx / "mBR0.mp3")), needs=("ckpt",),
    check=finite_npy("out/mBR0.npy"))

# --- generate: the numbers
for option, values in (("seconds", ("0", "-3", "nan", "inf", "abc", "1e-3")), ("samples", ("0", "-1", "2.5", "abc")),
                     ("sampling-dropout", ("-0.1", "1.5", "nan")), ("joint-limits", ("-1", "nan")),
                     ("upright", ("-5", "200", "nan")), ("latent-candidates", ("0", "-1", "2.5", "1e9"))):
    for value in values:
        extra = " --dropout-sampling" if option == "sampling-dropout" else ""
        cli(f"generate_{option.replace('-', '_')}_{value}", f"--{option} {value}",
            f"generate --checkpoint {CKPT} --music {WAV} --formats npy --out {{d}}/out --{option}={value}{extra}",
            keys=[flag(option, *(["joint_limit"] if option == "joint-limits" else []))], needs=GEN_NEEDS,
            check=NO_OUT, timeout=180)
cli("generate_joint_limits_inf", "--joint-limits inf (no limit, like 0)", f"{GEN} --joint-limits=inf",
    expect="either", keys=[flag("joint-limits", "joint_limit")], needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy"))
cli("generate_seconds_1", "--seconds 1, shorter than the 2-s seed", f"{GEN} --seconds 1", expect="either",
    keys=[flag("seconds")], needs=GEN_NEEDS)
cli("generate_seconds_1e9", "--seconds 1e9: refused for memory, at once", f"{GEN} --seconds 1e9",
    keys=[("--seconds", "seconds"), "memory"], needs=GEN_NEEDS, timeout=120, check=NO_OUT)
cli("generate_samples_10000", "--samples 10000 of 4-s dances: refused or done in batches",
    f"{GEN} --seconds 4 --samples 10000", expect="either", keys=[("--samples", "samples", "dances"), "memory"],
    needs=GEN_NEEDS, timeout=300, check=lambda ctx, r: None if len(list((ctx / "out").glob("*.npy"))) == 10000
    else "not 10000 dance files")
cli("generate_samples_3", "--samples 3", f"{GEN} --samples 3", expect="run", needs=GEN_NEEDS,
    check=lambda ctx, r: None if len(list((ctx / "out").glob("*.npy"))) == 3 else "not 3 dance files")
cli("generate_seconds_long_song_short", "--seconds 30 of an 8-s song (loops)", f"{GEN} --seconds 30", expect="run",
    needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy"))
cli("generate_sampling_dropout_without_flag", "--sampling-dropout 0.3 without --dropout-sampling",
    f"{GEN} --sampling-dropout 0.3", expect="either", keys=["--dropout-sampling"], needs=GEN_NEEDS)
cli("generate_latent_candidates_4", "--latent-candidates 4", f"{GEN} --latent-candidates 4", expect="run",
    needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy"))
cli("generate_upright_0", "--upright 0 (off)", f"{GEN} --upright 0", expect="run", needs=GEN_NEEDS,
    check=finite_npy("out/mBR0.npy"))

# --- generate: style and seed motion
for value, keys, expect in (("XX", ["XX"], "error"), ("7", ["7"], "error"), ("KR", ["KR"], "warn"),
                            ("Break", [], "run"), ("po", [], "run")):
    cli(f"generate_style_{value}", f"--style {value}", f"{GEN} --style {value}", expect=expect, keys=keys,
        needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy") if expect != "error" else NO_OUT)
cli("generate_seed_missing", "--seed-motion does not exist", f"{GEN} --seed-motion {{d}}/nosuch.npy",
    keys=["nosuch.npy"], needs=GEN_NEEDS, check=NO_OUT)
cli("generate_seed_dir", "--seed-motion a folder", f"{GEN} --seed-motion {{d}}/adir", keys=["adir"],
    setup=mkdir("adir"), needs=GEN_NEEDS, check=NO_OUT)
cli("generate_seed_pkl", "--seed-motion an AIST++ pkl", f"{GEN} --seed-motion {{d}}/seed.pkl", expect="run",
    setup=lambda ctx: PKL(ctx / "seed.pkl"), needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy"))
for tag, array, keys in (("short", lambda: frames_219(10), ["seed.npy", "40"]),
                         ("nan", lambda: np.where(np.arange(219) == 7, np.nan, frames_219()), ["seed.npy"]),
                         ("ones", lambda: np.ones((60, 219), np.float32), ["seed.npy", "rotation"]),
                         ("shape", lambda: np.zeros((60, 100), np.float32), ["seed.npy"]),
                         ("joints", lambda: joints(60), ["seed.npy"]),
                         ("complex", lambda: frames_219() * (1 + 0j), ["seed.npy"])):
    cli(f"generate_seed_{tag}", f"--seed-motion npy that is {tag}", f"{GEN} --seed-motion {{d}}/seed.npy",
        keys=keys, setup=npy("seed.npy", array), needs=GEN_NEEDS, check=NO_OUT,
        expect="either" if tag == "complex" else "error")
cli("generate_seed_malicious", "--seed-motion a malicious pkl never runs", f"{GEN} --seed-motion {{d}}/seed.pkl",
    keys=["seed.pkl"], setup=malicious("seed.pkl"), needs=GEN_NEEDS, check=all_of(no_marker, NO_OUT))
cli("generate_seed_bvh_garbage", "--seed-motion a .bvh that is text", f"{GEN} --seed-motion {{d}}/seed.bvh",
    keys=["seed.bvh"], setup=text("seed.bvh"), needs=GEN_NEEDS, check=NO_OUT)

# --- generate: outputs
GEN_NO_OUT = f"generate --checkpoint {CKPT} --music {WAV} --seconds 3 --formats npy"
cli("generate_out_is_file", "--out names a file", f"{GEN_NO_OUT} --out {{d}}/afile", keys=["afile"],
    setup=text("afile"), needs=GEN_NEEDS)
cli("generate_out_under_file", "--out below a file", f"{GEN_NO_OUT} --out {{d}}/afile/out", keys=["afile"],
    setup=text("afile"), needs=GEN_NEEDS)
cli("generate_out_unwritable", "--out in /proc", f"{GEN_NO_OUT} --out /proc/rd_misuse_out",
    keys=["/proc/rd_misuse_out"], needs=GEN_NEEDS)
cli("generate_out_readonly", "--out a read-only folder (as root: writable)", f"{GEN_NO_OUT} --out {{d}}/ro",
    expect="either", keys=["ro"], needs=GEN_NEEDS, setup=lambda ctx: (mkdir("ro")(ctx), os.chmod(ctx / "ro", 0o555)))
for value, keys, expect in (("", ["--formats"], "error"), ("bogus", ["bogus"], "error"),
                            ("npy,bogus", ["bogus"], "error"), (",", ["--formats"], "error"),
                            ("npy,npy", ["--formats"], "either"), ("NPY", ["NPY"], "either"),
                            ("npy,", ["--formats"], "either")):
    tag = {"": "empty", ",": "comma", "npy,": "trailing_comma", "npy,npy": "twice"}.get(value, value.replace(",", "_"))
    keys = [flag("formats") if key == "--formats" else key for key in keys]
    cli(f"generate_formats_{tag}", f"--formats '{value}'", f"generate --checkpoint {CKPT} --music {WAV} --seconds 3 "
        f"--out {{d}}/out --formats={value}", expect=expect, keys=keys, needs=GEN_NEEDS,
        check=NO_OUT if expect == "error" else exists("out/mBR0*"))
cli("generate_all_formats", "every format (mp4 included)", f"generate --checkpoint {CKPT} --music {WAV} --seconds 3 "
    "--out {d}/out", expect="run", needs=GEN_NEEDS,
    check=exists("out/mBR0.npy", "out/mBR0.pkl", "out/mBR0_joints.npy", "out/mBR0.bvh", "out/mBR0.mp4"))
for value in ("bogus",):
    cli(f"generate_beats_{value}", f"--beats {value}", f"{GEN} --beats {value}", keys=["--beats"], cheap=True,
        needs=GEN_NEEDS)
    cli(f"generate_motion_exemplar_{value}", f"--motion-exemplar {value}", f"{GEN} --motion-exemplar {value}",
        keys=["--motion-exemplar"], cheap=True, needs=GEN_NEEDS)
cli("generate_motion_exemplar_seed", "--motion-exemplar seed", f"{GEN} --motion-exemplar seed", expect="run",
    needs=GEN_NEEDS, check=finite_npy("out/mBR0.npy"))
cli("generate_sigterm_mp4", "SIGTERM while the mp4 is written: 143, no temporary left",
    f"generate --checkpoint {CKPT} --music {WAV} --out {{d}}/out --formats npy,mp4", expect="signal",
    keys=["terminated"], needs=GEN_NEEDS, signal=Signal(signal.SIGTERM, globs=("out/.*mp4*",), delay=120, after=0.1))
cli("generate_sigint_rollout", "Ctrl-C during a 120-s dance: 130, nothing left",
    f"generate --checkpoint {CKPT} --music {WAV} --seconds 120 --out {{d}}/out --formats npy", expect="signal",
    keys=["interrupted"], needs=GEN_NEEDS, signal=Signal(signal.SIGINT, delay=12), check=absent("out/*.npy"))
driver("generate_out_two_writers", "two generate runs into one --out at once: one is refused",
       """
       procs = [run_rd("generate", "--checkpoint", P["ckpt"], "--music", f"{P['aist_music']}/mBR0.wav",
                       "--seconds", "3", "--formats", "npy", "--out", str(D / "out")) for _ in range(2)]
       report_two(procs)
       """, keys=["--out", ("another", "in use", "lock", "busy")], needs=GEN_NEEDS)

# --- demo
DEMO = "demo --seconds 3 --out {d}/demo"
cli("demo_clip_bogus", "--clip bogus", "demo --clip bogus", keys=["--clip"], cheap=True)
cli("demo_music_and_clip", "--music and --clip together", f"demo --music {WAV} --clip amen", keys=["--clip"],
    cheap=True, needs=("aist",))
for value in ("0", "-1", "nan", "inf", "abc"):
    cli(f"demo_seconds_{value}", f"--seconds {value}", f"demo --seconds={value} --out {{d}}/demo",
        keys=[flag("seconds")], check=absent("demo"), timeout=180)
cli("demo_seconds_1e9", "--seconds 1e9: refused for memory", "demo --seconds 1e9 --out {d}/demo",
    keys=[("--seconds", "seconds"), "memory"], check=absent("demo"), timeout=120)
cli("demo_model_missing", "--model does not exist", f"{DEMO} --model {{d}}/nosuch", keys=["nosuch"],
    check=absent("demo"))
cli("demo_model_is_file", "--model names a file", f"{DEMO} --model {{d}}/afile", keys=["afile"],
    setup=text("afile"), check=absent("demo"))
cli("demo_model_damaged", "--model with a truncated params chunk", f"{DEMO} --model {{d}}/ckpt",
    keys=["checkpoints"], setup=damaged_ckpt("chunk"), needs=("ckpt",), check=absent("demo"))
cli("demo_step_bogus", "--step bogus", f"{DEMO} --step bogus", keys=["bogus"], check=absent("demo"))
cli("demo_style_bogus", "--style bogus", f"{DEMO} --style bogus", keys=["bogus"], check=absent("demo"))
cli("demo_music_missing", "--music does not exist", f"{DEMO} --music {{d}}/nosuch.wav", keys=["nosuch.wav"],
    check=absent("demo"))
cli("demo_music_dir", "--music a folder", f"{DEMO} --music {{d}}/songs", keys=["songs", "directory"],
    setup=mkdir("songs"), check=absent("demo"))
cli("demo_out_is_file", "--out names a file", "demo --seconds 3 --out {d}/afile", keys=["afile"],
    setup=text("afile"))
cli("demo_out_unwritable", "--out in /proc", "demo --seconds 3 --out /proc/rd_misuse_demo",
    keys=["/proc/rd_misuse_demo"])
cli("demo_valid", "a 3-s demo", DEMO, expect="run", check=exists("demo/*joints.npy", "demo/*.mp4"))
cli("demo_own_music", "a 3-s demo of the user's song", f"{DEMO} --music {WAV}", expect="run", needs=("aist",),
    check=exists("demo/*joints.npy"))
cli("demo_sigint", "Ctrl-C during a 60-s demo: 130", "demo --seconds 60 --out {d}/demo", expect="signal",
    keys=["interrupted"], signal=Signal(signal.SIGINT, delay=12))
driver("demo_out_two_writers", "two demos into one --out at once: one is refused",
       """
       procs = [run_rd("demo", "--seconds", "3", "--out", str(D / "demo")) for _ in range(2)]
       report_two(procs)
       """, keys=["--out", ("another", "in use", "lock", "busy")])

# --- evaluate
EV = "evaluate --protocol robustdancer --joints-fps 20 --cache-dir {d}/fcache --json {d}/r.json"
EV_OK = f"{EV} --pred {{eval_pred}} --gt {{eval_gt}}"
EV_NEEDS = ("eval",)
cli("evaluate_no_args", "no arguments", "evaluate", keys=["--pred"], cheap=True)
cli("evaluate_protocol_bogus", "--protocol bogus", "evaluate --pred {d} --gt {d} --protocol bogus --json {d}/r.json",
    keys=["--protocol"], cheap=True)
cli("evaluate_pred_missing", "--pred does not exist", f"{EV} --pred {{d}}/nosuch --gt {{eval_gt}}", keys=["nosuch"],
    needs=EV_NEEDS, check=absent("r.json"))
cli("evaluate_pred_is_file", "--pred a file, not a folder", f"{EV} --pred {{d}}/dance.npy --gt {{eval_gt}}",
    keys=["dance.npy", ("file", "directory", "folder")], setup=npy("dance.npy", lambda: joints()), needs=EV_NEEDS)
cli("evaluate_pred_empty", "--pred an empty folder", f"{EV} --pred {{d}}/empty --gt {{eval_gt}}", keys=["empty"],
    setup=mkdir("empty"), needs=EV_NEEDS, check=absent("r.json"))
cli("evaluate_pred_only_txt", "--pred holding no motion files", f"{EV} --pred {{d}}/pred --gt {{eval_gt}}",
    keys=["pred"], setup=text("pred/readme.txt"), needs=EV_NEEDS, check=absent("r.json"))
cli("evaluate_gt_missing", "--gt does not exist", f"{EV} --pred {{eval_pred}} --gt {{d}}/nosuch", keys=["nosuch"],
    needs=EV_NEEDS)
cli("evaluate_gt_empty", "--gt an empty folder", f"{EV} --pred {{eval_pred}} --gt {{d}}/empty", keys=["empty"],
    setup=mkdir("empty"), needs=EV_NEEDS)
cli("evaluate_gt_split_not_aist", "--gt-split test of a folder with no splits", f"{EV} --pred {{eval_pred}} "
    "--gt {eval_gt} --gt-split test", keys=["split"], needs=EV_NEEDS)
cli("evaluate_json_unwritable", "--json in /proc", "evaluate --protocol robustdancer --joints-fps 20 --pred "
    "{eval_pred} --gt {eval_gt} --cache-dir {d}/fcache --json /proc/rd_misuse.json", keys=["/proc/rd_misuse.json"],
    needs=EV_NEEDS)
cli("evaluate_json_is_dir", "--json names a folder", "evaluate --protocol robustdancer --joints-fps 20 --pred "
    "{eval_pred} --gt {eval_gt} --cache-dir {d}/fcache --json {d}/adir", keys=["adir"], setup=mkdir("adir"),
    needs=EV_NEEDS)
for option, value in (("frames", "abc"), ("frames", "0"), ("frames", "-5"), ("seed-frames", "-1"),
                    ("joints-fps", "0"), ("joints-fps", "-20"), ("joints-fps", "abc")):
    cli(f"evaluate_{option.replace('-', '_')}_{value}", f"--{option} {value}", f"{EV_OK} --{option}={value}",
        keys=[flag(option)], needs=EV_NEEDS, check=absent("r.json"))
cli("evaluate_frames_too_many", "--frames 100000 of 460-frame dances", f"{EV_OK} --frames 100000",
    expect="warn", keys=[flag("frames")], needs=EV_NEEDS)


def eval_pred_with(name, array):
    def write(ctx):
        write_joints_dir(ctx / "pred", 6, seed=50)
        if array is None:
            (ctx / "pred" / name).write_bytes(exploit_bytes(ctx / "MARKER"))
        elif isinstance(array, bytes):
            (ctx / "pred" / name).write_bytes(array)
        else:
            np.save(ctx / "pred" / name, array())
    return write


BAD = "gBR_sBM_cAll_d09_mBR0_ch09"
for tag, name, array in (("nan", f"{BAD}.npy", lambda: np.where(np.arange(3) == 1, np.nan, joints())),
                         ("shape", f"{BAD}.npy", lambda: np.zeros((460, 10), np.float32)),
                         ("truncated", f"{BAD}.npy", b"\x93NUMPY\x01\x00v\x00{'descr'"),
                         ("short", f"{BAD}.npy", lambda: joints(5)),
                         ("malicious", f"{BAD}.pkl", None),
                         ("not_rotations", f"{BAD}.npy", lambda: np.ones((460, 219), np.float32))):
    cli(f"evaluate_pred_{tag}", f"one generated file that is {tag}", f"{EV} --pred {{d}}/pred --gt {{eval_gt}}",
        keys=[BAD], setup=eval_pred_with(name, array), needs=EV_NEEDS,
        check=no_marker if tag == "malicious" else None if tag == "short" else absent("r.json"),
        expect="warn" if tag == "short" else "error")
cli("evaluate_music_dir_missing", "--music-dir does not exist", f"{EV_OK} --music-dir {{d}}/nosuch", keys=["nosuch"],
    needs=EV_NEEDS, check=absent("r.json"))
cli("evaluate_style_model_garbage", "--style-model a damaged npz", f"{EV_OK} --style --style-model {{d}}/svc.npz",
    keys=["svc.npz"], setup=text("svc.npz", b"PK\x03\x04garbage"), needs=EV_NEEDS)
cli("evaluate_cache_dir_is_file", "--cache-dir names a file", "evaluate --protocol robustdancer --joints-fps 20 "
    "--pred {eval_pred} --gt {eval_gt} --cache-dir {d}/afile --json {d}/r.json", keys=["afile"], setup=text("afile"),
    needs=EV_NEEDS)
cli("evaluate_small_gt", "FID from 5 GT dances: a covariance that cannot be estimated is said",
    f"{EV} --pred {{eval_pred}} --gt {{eval_gt_small}}", expect="warn", keys=["FID", "5"], needs=EV_NEEDS)
cli("evaluate_valid", "10 dances against 80", EV_OK, expect="run", needs=EV_NEEDS, check=exists("r.json"))
cli("evaluate_valid_style", "10 dances against 80, Acc_S", f"{EV_OK} --style --style-model {{d}}/svc.npz",
    expect="run", needs=EV_NEEDS, check=exists("r.json", "svc.npz"))

# --- evaluate-longterm
EL = "evaluate-longterm --gt {eval_gt} --json {d}/r.json --plot {d}/p.png"
EL_OK = f"{EL} --pred {{eval_long}}"
cli("longterm_no_args", "no arguments", "evaluate-longterm", keys=["--pred"], cheap=True)
cli("longterm_pred_missing", "--pred does not exist", f"{EL} --pred {{d}}/nosuch", keys=["nosuch"], needs=EV_NEEDS)
cli("longterm_pred_is_file", "--pred a file", f"{EL} --pred {{d}}/dance.npy", keys=["dance.npy"],
    setup=npy("dance.npy", lambda: joints(800)), needs=EV_NEEDS)
for option, value in (("interval", "0"), ("interval", "-3"), ("interval", "nan"), ("interval", "abc"),
                    ("window", "0"), ("window", "-1"), ("window", "inf")):
    cli(f"longterm_{option}_{value}", f"--{option} {value}", f"{EL_OK} --{option}={value}", keys=[flag(option)],
        needs=EV_NEEDS, check=absent("r.json", "p.png"))
cli("longterm_window_longer_than_dances", "--window 1000 s", f"{EL_OK} --window 1000", expect="warn",
    keys=[flag("window")], needs=EV_NEEDS)
cli("longterm_interval_tiny", "--interval 1e-6 (millions of anchors)", f"{EL_OK} --interval 1e-6", expect="either",
    keys=["--interval"], needs=EV_NEEDS, timeout=180)
cli("longterm_plot_unwritable", "--plot in /proc", "evaluate-longterm --pred {eval_long} --gt {eval_gt} "
    "--json {d}/r.json --plot /proc/rd_misuse.png", keys=["/proc/rd_misuse.png"], needs=EV_NEEDS,
    check=absent("r.json"))
cli("longterm_short_dances", "dances shorter than one window", f"{EL} --pred {{d}}/pred",
    keys=[("pred", "short", "frames", "generated dance")],
    setup=lambda ctx: write_joints_dir(ctx / "pred", 3, frames=10),
    needs=EV_NEEDS, expect="warn")
cli("longterm_valid", "two 40-s dances", EL_OK, expect="run", needs=EV_NEEDS, check=exists("r.json", "p.png"))

# --- import-release
IR = "import-release --out {d}/run"


def torch_zip(name, pickled):
    def write(ctx):
        with zipfile.ZipFile(ctx / name, "w") as archive:
            archive.writestr("archive/data.pkl", pickled(ctx))
            archive.writestr("archive/version", "3\n")
            archive.writestr("archive/byteorder", "little")
    return write


cli("import_no_args", "no arguments", "import-release", keys=[("CKPT", "--out")], cheap=True)
cli("import_missing", "CKPT does not exist", f"{IR} {{d}}/nosuch.pt", keys=["nosuch.pt"], check=absent("run"))
cli("import_dir", "CKPT a folder", f"{IR} {{d}}/adir", keys=["adir"], setup=mkdir("adir"), check=absent("run"))
cli("import_garbage", "CKPT a text file", f"{IR} {{d}}/model.pt", keys=["model.pt"], setup=text("model.pt"),
    check=absent("run"))
cli("import_legacy_malicious", "CKPT a malicious (legacy) pickle never runs", f"{IR} {{d}}/model.pt",
    keys=["model.pt"], setup=malicious("model.pt"), check=all_of(no_marker, absent("run")))
cli("import_zip_malicious", "CKPT a torch zip whose data.pkl is malicious never runs", f"{IR} {{d}}/model.pt",
    keys=["model.pt"], setup=torch_zip("model.pt", lambda ctx: exploit_bytes(ctx / "MARKER")),
    check=all_of(no_marker, absent("run")))
cli("import_zip_not_state_dict", "CKPT a torch zip holding a list", f"{IR} {{d}}/model.pt", keys=["model.pt"],
    setup=torch_zip("model.pt", lambda ctx: pickle.dumps([1, 2, 3], protocol=2)), check=absent("run"))
cli("import_npz_wrong_keys", "CKPT an npz of other keys", f"{IR} {{d}}/model.npz", keys=["model.npz"],
    setup=lambda ctx: np.savez(ctx / "model.npz", foo=np.zeros(3)), check=absent("run"))
cli("import_npz_truncated", "CKPT a truncated npz", f"{IR} {{d}}/model.npz", keys=["model.npz"],
    setup=lambda ctx: (np.savez(ctx / "model.npz", foo=np.zeros(1000)), truncate(ctx / "model.npz")),
    check=absent("run"))
cli("import_dims_missing", "--dims does not exist", f"{IR} {{d}}/model.npz --dims {{d}}/nosuch.json",
    keys=["nosuch.json"], setup=lambda ctx: np.savez(ctx / "model.npz", foo=np.zeros(3)), check=absent("run"))
cli("import_dims_garbage", "--dims not JSON", f"{IR} {{d}}/model.npz --dims {{d}}/dims.json", keys=["dims.json"],
    setup=steps(text("dims.json", "{heads: ten"), lambda ctx: np.savez(ctx / "model.npz", foo=np.zeros(3))),
    check=absent("run"))
cli("import_out_exists", "--out an existing workdir", "import-release {d}/model.npz --out {d}/ckpt",
    keys=["ckpt"], setup=lambda ctx: (ctx.copy_fixture("ckpt", "ckpt"), np.savez(ctx / "model.npz", foo=np.zeros(3))),
    needs=("ckpt",), check=exists("ckpt/checkpoints/*"))
cli("import_seeds_from_missing", "--seeds-from does not exist (the npz is bad too: either may be named)",
    f"{IR} {{d}}/model.npz --seeds-from {{d}}/nosuch", keys=[("nosuch", "model.npz")],
    setup=lambda ctx: np.savez(ctx / "model.npz", foo=np.zeros(3)), check=absent("run"))

# --- the Python API
MODEL = "model = rd_jax.load_model(P['ckpt'])"
SONG = "song = P['aist_music'] + '/mBR0.wav'"
M = f"{MODEL}\n{SONG}\n"
api("api_load_model_none", "load_model(None)", "rd_jax.load_model(None)", keys=["path", "None"])
api("api_load_model_int", "load_model(123)", "rd_jax.load_model(123)", keys=["path", "123"])
api("api_load_model_missing", "load_model of a missing folder", "rd_jax.load_model(str(D / 'nosuch'))",
    keys=["nosuch"])
api("api_load_model_file", "load_model of a file", "rd_jax.load_model(str(D / 'afile'))", keys=["afile"],
    setup=text("afile"))
api("api_load_model_empty", "load_model of an empty folder", "rd_jax.load_model(str(D / 'empty'))",
    keys=["empty"], setup=mkdir("empty"))
for step in ("'first'", "-1", "999", "2.5", "None"):
    api(f"api_load_model_step_{step.strip(chr(39))}", f"load_model(..., step={step})",
        f"rd_jax.load_model(P['ckpt'], step={step})", keys=["step"], needs=("ckpt",))
api("api_load_model_damaged_chunk", "load_model of a truncated params chunk", "rd_jax.load_model(str(D / 'ckpt'))",
    keys=["checkpoints"], setup=damaged_ckpt("chunk"), needs=("ckpt",))
api("api_load_model_damaged_metadata", "load_model of a truncated params/_METADATA",
    "rd_jax.load_model(str(D / 'ckpt'))", keys=["_METADATA"], setup=damaged_ckpt("metadata"), needs=("ckpt",))
api("api_load_model_bundled", "load_model() of the bundled model", "print(rd_jax.load_model().workdir)",
    expect="run")
for tag, call, keys in (
        ("music_none", "rd_jax.generate(model, None)", ["music", "None"]),
        ("music_int", "rd_jax.generate(model, 12345)", ["music", "12345"]),
        ("music_list_of_int", "rd_jax.generate(model, [song, 7])", ["music", "7"]),
        ("music_empty_list", "rd_jax.generate(model, [])", ["music"]),
        ("music_missing", "rd_jax.generate(model, str(D / 'nosuch.wav'))", ["nosuch.wav"]),
        ("music_dir", "rd_jax.generate(model, str(D))", [("directory", "folder")]),
        ("style_7", "rd_jax.generate(model, song, style=7)", ["style", "7"]),
        ("style_99", "rd_jax.generate(model, song, style=99)", ["style", "99"]),
        ("style_XX", "rd_jax.generate(model, song, style='XX')", ["XX"]),
        ("style_list_short", "rd_jax.generate(model, [song, song], style=['BR'])", ["style"]),
        ("samples_2.5", "rd_jax.generate(model, song, samples=2.5)", ["samples", "2.5"]),
        ("samples_0", "rd_jax.generate(model, song, samples=0)", ["samples", "0"]),
        ("samples_str", "rd_jax.generate(model, song, samples='2')", ["samples", "2"]),
        ("samples_true", "rd_jax.generate(model, song, samples=True)", ["samples"]),
        ("seconds_str", "rd_jax.generate(model, song, seconds='4')", ["seconds", "4"]),
        ("seconds_negative", "rd_jax.generate(model, song, seconds=-1)", ["seconds", "-1"]),
        ("seconds_zero", "rd_jax.generate(model, song, seconds=0)", ["seconds"]),
        ("seconds_nan", "rd_jax.generate(model, song, seconds=float('nan'))", ["seconds", "nan"]),
        ("seconds_inf", "rd_jax.generate(model, song, seconds=float('inf'))", ["seconds", "inf"]),
        ("seconds_complex", "rd_jax.generate(model, song, seconds=4j)", ["seconds"]),
        ("key_int", "rd_jax.generate(model, song, key=42)", ["key", "42"]),
        ("key_str", "rd_jax.generate(model, song, key='abc')", ["key", "abc"]),
        ("key_array3", "rd_jax.generate(model, song, key=np.array([1, 2, 3]))", ["key"]),
        ("key_two", "import jax\nrd_jax.generate(model, song, key=jax.random.split(jax.random.key(0), 2))",
         ["key"]),
        ("key_float", "rd_jax.generate(model, song, key=np.array([1.0, 2.0]))", ["key"]),
        ("model_str", "rd_jax.generate('bundled', song)", ["model"]),
        ("model_none", "rd_jax.generate(None, song)", ["model", "None"]),
        ("rollout_config_dict", "rd_jax.generate(model, song, rollout_config={'ground': True})", ["rollout_config"]),
        ("beats_bogus", "rd_jax.generate(model, song, beats='bogus')", ["beats", "bogus"]),
        ("seed_short", "rd_jax.generate(model, song, seed_motion=np.zeros((10, 219)))", ["seed_motion"]),
        ("seed_nan", "rd_jax.generate(model, song, seed_motion=np.full((60, 219), np.nan))", ["seed_motion"]),
        ("seed_shape", "rd_jax.generate(model, song, seed_motion=np.zeros((60, 100)))", ["seed_motion"]),
        ("seed_missing", "rd_jax.generate(model, song, seed_motion=str(D / 'nosuch.npy'))", ["nosuch.npy"]),
        ("seed_int", "rd_jax.generate(model, song, seed_motion=5)", ["seed_motion"]),
        ("features_100x5", "rd_jax.generate(model, rd_jax.Music(np.zeros((100, 5), np.float32), np.array([0, 20]), "
                           "np.array([10]), 5.0, 'mBR0', None))", ["features", "(100, 5)"]),
        ("features_nan", "rd_jax.generate(model, rd_jax.Music(np.full((100, 32), np.nan, np.float32), "
                         "np.array([0, 20]), np.array([10]), 5.0, 'mBR0', None), seconds=4)", ["features"]),
        ("features_1d", "rd_jax.generate(model, rd_jax.Music(np.zeros(100, np.float32), np.array([0, 20]), "
                        "np.array([10]), 5.0, 'mBR0', None))", ["features"]),
        ("onset_negative", "rd_jax.generate(model, rd_jax.Music(np.zeros((100, 32), np.float32), np.array([-5, 20]), "
                           "np.array([10]), 5.0, 'mBR0', None))", ["onset", "-5"]),
        ("onset_huge", "rd_jax.generate(model, rd_jax.Music(np.zeros((100, 32), np.float32), np.array([20, 10**6]), "
                       "np.array([10]), 5.0, 'mBR0', None))", ["onset", "1000000"]),
        ("beats_out_of_range", "rd_jax.generate(model, rd_jax.Music(np.zeros((100, 32), np.float32), np.array([20]), "
                               "np.array([100]), 5.0, 'mBR0', None), beats='beat_track')", ["beat", "100"]),
        ("onset_float", "rd_jax.generate(model, rd_jax.Music(np.zeros((100, 32), np.float32), np.array([2.5]), "
                        "np.array([10]), 5.0, 'mBR0', None))", ["onset"])):
    api(f"api_generate_{tag}", call.replace("\n", "; "), M + call, keys=keys, needs=GEN_NEEDS)
api("api_generate_seconds_1e9", "generate(seconds=1e9): refused for memory, at once",
    M + "rd_jax.generate(model, [song], seconds=1e9, progress=False)", keys=["seconds", "memory"], needs=GEN_NEEDS,
    timeout=120)
api("api_generate_samples_10000", "generate(samples=10000, seconds=4): refused or done in batches",
    M + "d = rd_jax.generate(model, song, samples=10000, seconds=4, progress=False)\nassert len(d.names) == 10000",
    expect="either", keys=[("samples", "dances"), "memory"], needs=GEN_NEEDS, timeout=400)
api("api_generate_valid_numpy_ints", "generate with numpy numbers and a legacy key",
    M + "import jax\nd = rd_jax.generate(model, song, seconds=np.float32(2.5), samples=np.int64(2), "
    "key=jax.random.PRNGKey(3), progress=False)\nassert d.frames.shape[0] == 2 and np.isfinite(d.frames).all()",
    expect="run", needs=GEN_NEEDS)
api("api_generate_music_features", "generate from music_features()",
    M + "d = rd_jax.generate(model, rd_jax.music_features(song), seconds=2.5, progress=False)\n"
    "assert np.isfinite(d.joints).all()", expect="run", needs=GEN_NEEDS)
for tag, call, keys in (("none", "rd_jax.music_features(None)", ["path", "None"]),
                        ("int", "rd_jax.music_features(123)", ["path", "123"]),
                        ("missing", "rd_jax.music_features(str(D / 'nosuch.wav'))", ["nosuch.wav"]),
                        ("dir", "rd_jax.music_features(str(D))", [("directory", "folder")]),
                        ("text", "rd_jax.music_features(str(D / 'x.wav'))", ["x.wav"]),
                        ("empty", "rd_jax.music_features(str(D / 'e.wav'))", ["e.wav"])):
    api(f"api_music_features_{tag}", call, call, keys=keys,
        setup=steps(text("x.wav"), lambda ctx: write_wav(ctx / "e.wav", np.zeros(0, np.float32))))
api("api_music_features_silent", "music_features of 8 s of silence",
    "m = rd_jax.music_features(str(D / 's.wav'))\nassert np.isfinite(m.features).all()", expect="either",
    keys=["s.wav"], setup=lambda ctx: write_wav(ctx / "s.wav", np.zeros(8 * WAV_RATE, np.float32)))
DANCES = M + "dances = rd_jax.generate(model, song, seconds=2.5, progress=False)\n"
for tag, call, keys in (("formats_empty", "print(rd_jax.save(dances, D / 'out', formats=[]))", ["formats"]),
                        ("formats_str", "print(rd_jax.save(dances, D / 'out', formats='npy'))", ["formats", "npy"]),
                        ("formats_bogus", "rd_jax.save(dances, D / 'out', formats=['bogus'])", ["bogus"]),
                        ("formats_none", "rd_jax.save(dances, D / 'out', formats=None)", ["formats"]),
                        ("dances_none", "rd_jax.save(None, D / 'out')", ["dances", "None"]),
                        ("dances_array", "rd_jax.save(dances.frames, D / 'out')", ["dances"]),
                        ("out_none", "rd_jax.save(dances, None)", ["out", "None"]),
                        ("out_file", "rd_jax.save(dances, D / 'afile', formats=['npy'])", ["afile"]),
                        ("out_proc", "rd_jax.save(dances, '/proc/rd_misuse_out', formats=['npy'])",
                         ["/proc/rd_misuse_out"])):
    api(f"api_save_{tag}", call, DANCES + call, keys=keys, needs=GEN_NEEDS, setup=text("afile"), check=NO_OUT)
api("api_save_valid", "save(dances, out, formats=['npy', 'joints'])",
    DANCES + "rd_jax.save(dances, D / 'out', formats=['npy', 'joints'], progress=False)", expect="run",
    needs=GEN_NEEDS, check=exists("out/mBR0*.npy"))
api("api_save_twice", "save twice into one folder (overwrites)",
    DANCES + "for _ in range(2):\n    rd_jax.save(dances, D / 'out', formats=['npy'], progress=False)", expect="run",
    needs=GEN_NEEDS, check=exists("out/mBR0*.npy"))
for tag, call, keys in (("pred_none", "rd_jax.evaluate(None, P['eval_gt'])", ["pred", "None"]),
                        ("gt_none", "rd_jax.evaluate(P['eval_pred'], None)", ["gt", "None"]),
                        ("protocol_int", "rd_jax.evaluate(P['eval_pred'], P['eval_gt'], protocol=3)", ["protocol"]),
                        ("protocol_bogus", "rd_jax.evaluate(P['eval_pred'], P['eval_gt'], protocol='bogus')",
                         ["bogus"]),
                        ("gt_missing", "rd_jax.evaluate(P['eval_pred'], str(D / 'nosuch'))", ["nosuch"]),
                        ("pred_file", "rd_jax.evaluate(P['eval_pred'] + '/' + sorted(os.listdir(P['eval_pred']))[0], "
                                      "P['eval_gt'])", [("file", "directory", "folder")]),
                        ("joints_fps_zero", "rd_jax.evaluate(P['eval_pred'], P['eval_gt'], joints_fps=0, cache=False)",
                         [("joints_fps", "joints-fps")])):
    api(f"api_evaluate_{tag}", call, call, keys=keys, needs=EV_NEEDS)
api("api_evaluate_valid", "evaluate of two folders",
    "r = rd_jax.evaluate(P['eval_pred'], P['eval_gt'], joints_fps=20, cache=False, progress=False)\n"
    "assert np.isfinite(r['FID_k'])", expect="run", needs=EV_NEEDS)
RELEASED = "from rd_jax import released\n"
for tag, call, keys in (
        ("load_none", "released.load_released(None)", ["workdir", "None"]),
        ("load_missing", "released.load_released(str(D / 'nosuch'))", ["nosuch"]),
        ("load_damaged", "released.load_released(str(D / 'ckpt'))", ["checkpoints"]),
        ("generate_model_none", "m, p = released.load_released(P['ckpt'])\n"
                                "released.released_generate(None, p, 0, 0, 0, 0)", ["model", "None"]),
        ("generate_seed_shape", "m, p = released.load_released(P['ckpt'])\nreleased.released_generate(m, p, "
                                "np.zeros((1, 30, 221)), np.zeros((1, 50), int), np.zeros((1, 50, 32)), "
                                "np.zeros((1, 40, 221)))", ["seed", "(1, 30, 221)"]),
        ("generate_style_nan", "m, p = released.load_released(P['ckpt'])\nreleased.released_generate(m, p, "
                               "np.zeros((1, 40, 221)), np.zeros((1, 50), int), np.zeros((1, 50, 32)), "
                               "np.full((1, 40, 221), np.nan))", ["style", "nan"]),
        ("generate_music_short", "m, p = released.load_released(P['ckpt'])\nreleased.released_generate(m, p, "
                                 "np.zeros((1, 40, 221)), np.zeros((1, 50), int), np.zeros((1, 10, 32)), "
                                 "np.zeros((1, 40, 221)))", ["music"]),
        ("generate_params_none", "m, p = released.load_released(P['ckpt'])\nreleased.released_generate(m, None, "
                                 "np.zeros((1, 40, 221)), np.zeros((1, 50), int), np.zeros((1, 50, 32)), "
                                 "np.zeros((1, 40, 221)))", ["params"])):
    api(f"api_released_{tag}", call.replace("\n", "; "), RELEASED + call, keys=keys, needs=("ckpt",),
        setup=damaged_ckpt("chunk") if tag == "load_damaged" else None)
api("api_released_valid", "released_generate of 20 steps from the bundled model",
    RELEASED + "m, p = released.load_released(P['ckpt'])\nout = released.released_generate(m, p, "
    "np.zeros((1, 40, 221), np.float32), np.zeros((1, 99), int), np.zeros((1, 59, 32), np.float32), "
    "np.zeros((1, 40, 221), np.float32))\nassert out.shape == (1, 60, 219), out.shape", expect="run", needs=("ckpt",))


# ---------------------------------------------------------------------------------------------
# Snippet and driver wrappers (run by the tree's Python)

API_PRELUDE = '''\
import json, os, pathlib, sys
import numpy as np
D = pathlib.Path.cwd()
P = json.loads(os.environ["MISUSE_PATHS"])
import rd_jax


def _case():
{body}


try:
    _case()
except BaseException as error:
    from rd_jax.errors import UserError
    if isinstance(error, UserError):  # the API's clean refusal: its message, as the command line shows it
        print(f"error: ({{type(error).__name__}}) {{error}}", file=sys.stderr)
        sys.exit(2)
    raise
'''

DRIVER_PRELUDE = '''\
import json, os, pathlib, subprocess, sys, time
D = pathlib.Path.cwd()
P = json.loads(os.environ["MISUSE_PATHS"])


def run_rd(*args):
    return subprocess.Popen([sys.executable, "-m", "rd_jax", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def report_two(procs):
    """Both exit 0: say so on stdout and exit 0 (the last writer won silently); else pass on
    the failing one's stderr and exit status."""
    results = [(p.wait(), *p.communicate()) for p in procs]
    failed = [r for r in results if r[0] != 0]
    for status, out, err in results:
        print(f"[writer exit {{status}}] {{out.strip()[:200]}}")
    if not failed:
        print("both writers exit 0")
        sys.exit(0)
    sys.stderr.write(failed[0][2])
    sys.exit(failed[0][0] if len(failed) == 1 else 97)


{body}
'''


# ---------------------------------------------------------------------------------------------
# Fixtures

def tree_key(tree: pathlib.Path) -> str:
    """The tree's name, commit and a hash of its uncommitted changes to rd_jax/."""
    def git(*args):
        return subprocess.run(["git", "-C", str(tree), *args], capture_output=True, text=True).stdout
    head = git("rev-parse", "--short=10", "HEAD").strip() or "nogit"
    dirty = hashlib.sha1(git("diff", "HEAD", "--", "rd_jax").encode()).hexdigest()[:8]
    return f"{tree.name}-{head}-{dirty}"


class Fixtures:
    def __init__(self, root: pathlib.Path, tree: pathlib.Path, python: str, env: dict):
        self.root, self.tree, self.python, self.env = root, tree, python, env
        self.common = root / "common"
        self.mine = root / tree_key(tree)
        self.lock = threading.Lock()
        self.failed: dict[str, str] = {}

    def paths(self) -> dict:
        return {"aist": str(self.common / "aist" / "aist"), "aist_music": str(self.common / "aist" / "music"),
                "eval_pred": str(self.common / "eval" / "pred"), "eval_gt": str(self.common / "eval" / "gt"),
                "eval_gt_small": str(self.common / "eval" / "gt_small"),
                "eval_long": str(self.common / "eval" / "long"),
                "ckpt": str(self.mine / "ckpt"), "cache": str(self.mine / "cache"), "tree": str(self.tree)}

    def build(self, names) -> None:
        for name in ("aist", "eval", "ckpt", "cache"):
            if name in names or (name == "aist" and "cache" in names):
                try:
                    getattr(self, f"_build_{name}")()
                except Exception as error:  # noqa: BLE001 - recorded, the cases needing it become "harness"
                    self.failed[name] = f"{type(error).__name__}: {error}"

    @staticmethod
    def _once(folder: pathlib.Path, write) -> None:
        if (folder / ".complete").exists():
            return
        shutil.rmtree(folder, ignore_errors=True)
        staging = folder.with_name(folder.name + ".building")
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        write(staging)
        (staging / ".complete").write_text("")
        staging.rename(folder)

    def _build_aist(self):
        self._once(self.common / "aist", build_aist_tree)

    def _build_eval(self):
        def write(root):
            write_joints_dir(root / "pred", 10, seed=100)
            write_joints_dir(root / "gt", 80, seed=0)
            write_joints_dir(root / "gt_small", 5, seed=0)
            write_joints_dir(root / "long", 2, frames=800, seed=300)
        self._once(self.common / "eval", write)

    def _build_ckpt(self):
        self._once(self.mine / "ckpt", lambda root: shutil.copytree(
            self.tree / "rd_jax" / "assets" / "bundled_model", root, dirs_exist_ok=True))

    def _build_cache(self):
        def write(root):
            out = root / "cache"
            result = subprocess.run([self.python, "-m", "rd_jax", "preprocess", "--aist", self.paths()["aist"],
                                     "--music", self.paths()["aist_music"], "--out", str(out), "--workers", "1"],
                                    cwd=root, env=self.env, capture_output=True, text=True, timeout=900)
            if result.returncode:
                raise RuntimeError(f"preprocess of the fixture failed: {result.stderr[-2000:]}")
            for item in out.iterdir():
                item.rename(root / item.name)
            out.rmdir()
        self._once(self.mine / "cache", write)


# ---------------------------------------------------------------------------------------------
# Running one case

# Run before the case's command, in its process (exec'd into it; preexec_fn is unsafe with the
# harness's threads): RLIMIT_AS, and SIGINT back to its default (a harness started in the
# background has it ignored, and an ignored signal stays ignored across exec).
LIMITS = ("import os, resource, signal, sys; "
          "resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[1]), int(sys.argv[1]))); "
          "signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[2], sys.argv[2:])")


def session_pids(sid: int) -> list[int]:
    """Live processes of session `sid` (the case's process and whatever it started)."""
    found = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def list_files(folder: pathlib.Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def is_leftover(relative: str) -> bool:
    """A temporary or lock that a finished or stopped command should not leave behind."""
    parts = pathlib.PurePath(relative).parts
    return any(part.startswith(".") or "orbax-checkpoint-tmp" in part for part in parts)


def run_case(case: Case, tree: pathlib.Path, fixtures: Fixtures, python: str, env: dict, base: pathlib.Path,
             keep: bool = False) -> dict:
    record = {"name": case.name, "group": case.group, "what": case.what, "expect": case.expect}
    missing = [n for n in case.needs if n in fixtures.failed]
    if missing:
        return {**record, "category": "harness", "reason": f"fixture {missing[0]}: {fixtures.failed[missing[0]]}",
                "rc": None, "wall_s": 0.0, "stderr": "", "stdout": ""}
    case_dir = pathlib.Path(tempfile.mkdtemp(prefix=f"{case.name}.", dir=base))
    ctx = Context(case_dir, fixtures.paths())
    try:
        try:
            if case.setup is not None:
                case.setup(ctx)
        except Exception as error:  # noqa: BLE001
            return {**record, "category": "harness", "reason": f"setup failed: {type(error).__name__}: {error}",
                    "rc": None, "wall_s": 0.0, "stderr": "", "stdout": ""}
        before = list_files(case_dir)
        case_env = {**env, "MISUSE_PATHS": json.dumps(ctx.paths)}
        if case.argv is not None:
            command = [python, "-m", "rd_jax", *[word.format(**ctx.paths) for word in case.argv]]
        else:
            script = case_dir / "_case.py"
            if case.code is not None:
                script.write_text(API_PRELUDE.format(body=textwrap.indent(case.code, "    ")))
            else:
                script.write_text(DRIVER_PRELUDE.format(body=case.driver))
            command = [python, str(script)]
            before = list_files(case_dir)
        result = execute(command, case_dir, case_env, case.timeout, case.signal)
        result["new_files"] = sorted(list_files(case_dir) - before)
        result["leftovers"] = [f for f in result["new_files"] if is_leftover(f)]
        problem = None
        # an "either" case's check is about its outputs: it applies when it ran
        if not result["timed_out"] and not (case.expect in ("either", "warn") and result["rc"] != 0):
            try:
                problem = case.check(ctx, result) if case.check is not None else None
            except Exception as error:  # noqa: BLE001
                problem = f"the case's check failed: {type(error).__name__}: {error}"
        category, reason = classify(case, result, problem)
        return {**record, "category": category, "reason": reason, "rc": result["rc"],
                "wall_s": round(result["wall_s"], 2), "signal_sent": result["signal_sent"],
                "timed_out": result["timed_out"], "problem": problem, "leftovers": result["leftovers"],
                "stray": result["stray"], "stdout": clip(result["stdout"], 4000), "stderr": clip(result["stderr"]),
                "new_files": result["new_files"][:50], "command": [os.path.basename(command[0]), *command[1:]]}
    finally:
        if keep:
            print(f"  kept {case_dir}", file=sys.stderr)
        else:
            for path in case_dir.rglob("*"):  # a read-only folder of the case
                if path.is_dir() and not os.access(path, os.W_OK):
                    path.chmod(0o755)
            shutil.rmtree(case_dir, ignore_errors=True)


def clip(text: str, limit: int = 20000) -> str:
    """`text` whole, or its head and tail (a traceback's first line and the error's last)."""
    return text if len(text) <= limit else text[:limit // 4] + "\n[...]\n" + text[-3 * limit // 4:]


def reclassify(results: list[dict]) -> list[dict]:
    """Outcomes stored by an earlier run, classified again by the table as it is now (its
    keywords and expectations; the checks of outputs are not run again: their stored verdict
    is kept). Cases no longer in the table are dropped."""
    by_name = {case.name: case for case in CASES}
    again = []
    for record in results:
        case = by_name.get(record["name"])
        if case is None:
            continue
        if record.get("rc") is None and not record.get("timed_out"):  # never ran (harness)
            again.append(record)
            continue
        result = {key: record.get(key) for key in ("rc", "stdout", "stderr", "timed_out", "signal_sent")}
        result["timed_out"] = bool(result["timed_out"]) or record["category"] == "timeout"
        result.update(leftovers=record.get("leftovers") or [], stray=record.get("stray") or [])
        problem = record.get("problem")
        if "problem" not in record and record["category"] == "wrong_silently" and \
                not record["reason"].startswith("exit 0 "):  # a run stored before "problem" was
            problem = record["reason"]
        if case.expect in ("either", "warn") and record["rc"] != 0:
            problem = None
        category, reason = classify(case, result, problem)
        again.append({**record, "expect": case.expect, "what": case.what, "category": category, "reason": reason})
    return again


def execute(command, cwd, env, timeout, sig: Signal | None) -> dict:
    start = time.monotonic()
    limited = [sys.executable, "-S", "-c", LIMITS, str(int(MEMORY_LIMIT)), *command]
    process = subprocess.Popen(limited, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               stdin=subprocess.DEVNULL, text=True, errors="replace", start_new_session=True)
    output = {}
    reader = threading.Thread(target=lambda: output.update(zip(("stdout", "stderr"), process.communicate())))
    reader.start()
    signal_sent, timed_out = None, False
    if sig is not None:
        while process.poll() is None:
            elapsed = time.monotonic() - start
            busy = any(any(cwd.glob(pattern)) for pattern in sig.globs) or (
                sig.children and len(session_pids(process.pid)) > sig.children)
            if busy or elapsed >= sig.delay:
                time.sleep(sig.after)
                if process.poll() is None:
                    try:
                        (os.killpg if sig.group else os.kill)(process.pid, sig.signum)
                        signal_sent = f"{signal.Signals(sig.signum).name} after {time.monotonic() - start:.1f} s" + \
                            (" (busy)" if busy else " (delay)")
                    except ProcessLookupError:
                        pass
                break
            if elapsed > timeout:
                break
            time.sleep(0.05)
    reader.join(max(0.0, timeout - (time.monotonic() - start)))
    if reader.is_alive():
        timed_out = True
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        reader.join()
    wall = time.monotonic() - start
    # processes the case started and left running (workers, a second writer)
    stray = session_pids(process.pid)
    deadline = time.monotonic() + 5
    while stray and time.monotonic() < deadline:
        time.sleep(0.2)
        stray = session_pids(process.pid)
    if stray:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
    return {"rc": process.returncode, "stdout": output.get("stdout", ""), "stderr": output.get("stderr", ""),
            "wall_s": wall, "timed_out": timed_out, "signal_sent": signal_sent, "stray": stray}


# ---------------------------------------------------------------------------------------------
# Classifying an outcome

USAGE_END = re.compile(r"^\S.*: error: ")
ERROR_LINE = re.compile(r"^(\S+: )?error: |^[\w.]*(Error|Exception): ")
LEAKED_WARNING = re.compile(r"\.py:\d+: \w*Warning: ")
MEMORY_MARKERS = ("MemoryError", "std::bad_alloc", "RESOURCE_EXHAUSTED", "Cannot allocate memory",
                  "Out of memory", "out of memory")


def message_lines(stderr: str, signal_case: bool = False) -> tuple[list[str], list[str], bool]:
    """(the error message's lines, the notes and warnings, whether a Python warning leaked):
    stderr without progress output, argparse's usage block, notes and warnings."""
    lines = [line.rstrip() for chunk in stderr.split("\n") for line in chunk.split("\r")]
    lines = [line for line in lines if line.strip()]
    kept, said, leaked, skip_next = [], [], False, False
    in_usage = False
    for line in lines:
        if skip_next:  # the source line a leaked Python warning prints after itself
            skip_next = False
            continue
        if LEAKED_WARNING.search(line):
            leaked, skip_next = True, True
            said.append(line)
            continue
        if line.startswith("usage:"):
            in_usage = True
            continue
        if in_usage:
            if USAGE_END.match(line):
                in_usage = False
                kept.append(line)
            continue
        if line.startswith(("note:", "warning:", "Warning:")):
            said.append(line)
            continue
        kept.append(line)
    start = next((i for i, line in enumerate(kept) if ERROR_LINE.match(line)), None)
    if start is None and signal_case:
        start = next((i for i, line in enumerate(kept) if line.strip() in ("interrupted", "terminated")), None)
    if start is not None:
        kept = kept[start:]
    return kept, said, leaked


def missing_keywords(text: str, keys) -> list[str]:
    low = text.lower()
    missing = []
    for key in keys:
        options = key if isinstance(key, tuple) else (key,)
        if not any(option.lower() in low for option in options):
            missing.append(" or ".join(options))
    return missing


def first_lines(text: str, count: int = 3, width: int = 240) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return " | ".join(line[:width] for line in lines[:count])


def classify(case: Case, result: dict, problem: str | None) -> tuple[str, str]:
    out, err, rc = result["stdout"], result["stderr"], result["rc"]
    both = out + "\n" + err
    if result["timed_out"]:
        return "timeout", f"no end after {case.timeout:.0f} s"
    if case.signal is not None and result["signal_sent"] is None and rc == 0:
        return "harness", "the command finished before the signal was sent"
    sent = case.signal.signum if case.signal is not None and result["signal_sent"] else None
    if rc != 0 and any(marker in both for marker in MEMORY_MARKERS):
        return "killed", "ran out of memory: " + next(m for m in MEMORY_MARKERS if m in both)
    if "Traceback (most recent call last)" in both or "Exception ignored" in both:
        tail = [line for line in err.splitlines() if line.strip()]
        return "traceback", (tail[-1][:300] if tail else "traceback")
    if rc is not None and rc < 0 and -rc != sent:
        return "killed", f"died of {signal.Signals(-rc).name}"
    message, said, leaked = message_lines(err, signal_case=sent is not None)
    extra = " (a Python warning leaked)" if leaked and case.argv is not None else ""
    if result["leftovers"]:
        problem = problem or f"left behind: {', '.join(result['leftovers'][:5])}"
    if result["stray"]:
        problem = problem or f"left {len(result['stray'])} processes running"
    if case.expect == "signal" and sent is not None:
        if rc == 0:
            return "wrong_silently", f"exit 0 after {result['signal_sent']}"
        if problem:
            return "wrong_silently", problem
        if rc == -sent:
            return "cryptic", f"killed by {signal.Signals(sent).name} without a word (exit {rc})"
        if rc != 128 + sent:
            return "cryptic", f"exit {rc} after {signal.Signals(sent).name} (expected {128 + sent}): " + \
                first_lines("\n".join(message))
    if rc == 0:
        if case.expect == "error":
            return "wrong_silently", "exit 0 where an error was expected: " + (first_lines(out, 2) or "no output")
        if problem:
            return "wrong_silently", problem
        if case.expect == "warn":
            told = [line for line in said if not missing_keywords(line, case.keys)]
            if not told:
                return "wrong_silently", "exit 0 without a warning naming " + " and ".join(case.keys_text())
            return "ran", "ran and said so: " + told[0][:300]
        return "ran", "ran" + extra
    # a nonzero exit
    if case.expect == "run":
        return "refused", f"exit {rc}: " + first_lines("\n".join(message))
    if problem:
        return "wrong_silently", f"{problem} (exit {rc})"
    if not message:
        return "cryptic", f"exit {rc} without a message"
    if len(message) > MESSAGE_LINES:
        return "cryptic", f"a {len(message)}-line message: " + first_lines("\n".join(message))
    missing = missing_keywords("\n".join(message), case.keys)
    if missing:
        return "cryptic", f"message lacks {missing}: " + first_lines("\n".join(message))
    return "clean_error", first_lines("\n".join(message), 2) + extra



# ---------------------------------------------------------------------------------------------
# The command line

def select(patterns: str | None, cheap: bool = False) -> list[Case]:
    chosen = CASES
    if patterns:
        wanted = [p.strip() for p in patterns.split(",") if p.strip()]
        names = {c.name for c in chosen}
        patterns = [p if any(ch in p for ch in "*?[") or p in names else f"*{p}*" for p in wanted]
        chosen = [c for c in chosen if any(fnmatch.fnmatchcase(c.name, p) for p in patterns)]
    if cheap:
        chosen = [c for c in chosen if c.cheap]
    return chosen


def case_env(tree: pathlib.Path, fixtures_root: pathlib.Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "XLA_", "RD_JAX_", "PYTHON"))}
    home = fixtures_root / "home"
    home.mkdir(parents=True, exist_ok=True)
    env.update({"PYTHONPATH": str(tree), "HOME": str(home), "JAX_PLATFORMS": "cpu",
                "JAX_COMPILATION_CACHE_DIR": str(fixtures_root / "jax_cache"),
                "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
                "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0", "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"})
    env.pop("XDG_CACHE_HOME", None)
    return env


def run_table(cases, tree, fixtures_root, jobs=1, keep=False, python=sys.executable, progress=True) -> list[dict]:
    tree = pathlib.Path(tree).resolve()
    if not (tree / "rd_jax" / "__init__.py").exists():
        raise SystemExit(f"error: --tree {tree}: no rd_jax/ package there")
    fixtures_root = pathlib.Path(fixtures_root).resolve()
    env = case_env(tree, fixtures_root)
    fixtures = Fixtures(fixtures_root, tree, python, env)
    needs = {n for c in cases for n in c.needs}
    if needs:
        started = time.monotonic()
        fixtures.build(needs)
        if progress:
            print(f"fixtures {sorted(needs)} ready in {time.monotonic() - started:.0f} s under {fixtures_root}"
                  + (f"; FAILED: {fixtures.failed}" if fixtures.failed else ""), file=sys.stderr)
    base = pathlib.Path(tempfile.mkdtemp(prefix="rd_misuse_cases."))
    results = []
    try:
        with concurrent.futures.ThreadPoolExecutor(max(1, jobs)) as pool:
            futures = {pool.submit(run_case, c, tree, fixtures, python, env, base, keep): c for c in cases}
            for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
                record = future.result()
                results.append(record)
                if progress:
                    print(f"[{done}/{len(cases)}] {record['category']:<14} {record['wall_s']:6.1f} s  "
                          f"{record['name']}: {record['reason'][:150]}", file=sys.stderr, flush=True)
    finally:
        if not keep:
            shutil.rmtree(base, ignore_errors=True)
    order = {c.name: i for i, c in enumerate(CASES)}
    return sorted(results, key=lambda r: order[r["name"]])


def counts(results) -> dict:
    found = collections.Counter(r["category"] for r in results)
    return {category: found.get(category, 0) for category in CATEGORIES}


def report(results, out=sys.stdout) -> None:
    total = counts(results)
    print(f"{len(results)} cases: " + ", ".join(f"{n} {c}" for c, n in total.items() if n), file=out)
    for category in CATEGORIES:
        if category in CLEAN:
            continue
        chosen = [r for r in results if r["category"] == category]
        if chosen:
            print(f"\n{category} ({len(chosen)}):", file=out)
            for r in chosen:
                print(f"  {r['name']}: {r['what']}\n      why: {r['reason'][:400]}", file=out)
                text = r.get("stderr", "") or r.get("stdout", "")
                if category == "traceback":  # where it was raised: the traceback's last lines
                    text = "\n".join([line for line in text.splitlines() if line.strip()][-3:])
                shown = first_lines(text, 3, 200)
                if shown:
                    print(f"      output: {shown}", file=out)


def compare(before_path, after_path, out=sys.stdout) -> None:
    before = {r["name"]: r for r in json.loads(pathlib.Path(before_path).read_text())["results"]}
    after = {r["name"]: r for r in json.loads(pathlib.Path(after_path).read_text())["results"]}
    common = [n for n in after if n in before]
    b, a = counts([before[n] for n in common]), counts([after[n] for n in common])
    print(f"{len(common)} cases in both: " + ", ".join(f"{c} {b[c]} -> {a[c]}" for c in CATEGORIES if b[c] or a[c]),
          file=out)
    changed = [n for n in common if before[n]["category"] != after[n]["category"]]
    print(f"\n{len(changed)} changed:", file=out)
    for n in changed:
        print(f"  {n}: {before[n]['category']} -> {after[n]['category']}", file=out)
    remaining = [n for n in common if after[n]["category"] not in CLEAN]
    print(f"\n{len(remaining)} not clean after:", file=out)
    for n in remaining:
        print(f"  {n} [{after[n]['category']}]: {after[n]['reason'][:300]}", file=out)


def main(argv=None) -> int:
    global MEMORY_LIMIT
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--tree", type=pathlib.Path, help="source tree whose rd_jax/ is tested")
    parser.add_argument("--only", help="comma-separated case names or patterns (fnmatch; a word that is no "
                                       "case's name matches the names containing it)")
    parser.add_argument("--cheap", action="store_true", help="only the cases that need no JAX (about 1 s each)")
    parser.add_argument("--jobs", type=int, default=1, help="cases run at once (default 1)")
    parser.add_argument("--json", type=pathlib.Path, help="write every case's outcome here")
    parser.add_argument("--fixtures", type=pathlib.Path, default=pathlib.Path("/tmp/rd_misuse_fixtures"),
                        help="shared inputs, built once per tree (default /tmp/rd_misuse_fixtures)")
    parser.add_argument("--keep", action="store_true", help="keep each case's directory")
    parser.add_argument("--memory-gb", type=float, default=MEMORY_LIMIT / 1024 ** 3,
                        help="address-space limit (RLIMIT_AS) of each case's process (default 6)")
    parser.add_argument("--list", action="store_true", help="list the selected cases and exit")
    parser.add_argument("--compare", nargs=2, metavar=("BEFORE.json", "AFTER.json"),
                        help="counts before -> after of two runs' JSON, and what is not clean after")
    parser.add_argument("--reclassify", type=pathlib.Path, metavar="RUN.json",
                        help="classify a run's stored outcomes again by the table as it is now (no case is "
                             "run; the output checks' stored verdicts are kept), report, and with --json write "
                             "them there")
    args = parser.parse_args(argv)
    if args.compare:
        compare(*args.compare)
        return 0
    if args.reclassify:
        stored = json.loads(args.reclassify.read_text())
        stored["results"] = reclassify(stored["results"])
        stored["counts"] = counts(stored["results"])
        if args.json:
            args.json.write_text(json.dumps(stored, indent=1))
        report(stored["results"])
        return 0
    cases = select(args.only, args.cheap)
    if args.list:
        for c in cases:
            how = " ".join(c.argv) if c.argv is not None else (c.code or c.driver).replace("\n", "; ")
            print(f"{c.name:<46} {c.expect:<7} {c.what}\n{'':<46} {how[:200]}")
        print(f"{len(cases)} cases")
        return 0
    if args.tree is None:
        parser.error("--tree is required (or --list / --compare)")
    if not cases:
        parser.error(f"no case matches --only {args.only}")
    MEMORY_LIMIT = args.memory_gb * 1024 ** 3
    started = time.monotonic()
    results = run_table(cases, args.tree, args.fixtures, args.jobs, args.keep)
    wall = time.monotonic() - started
    if args.json:
        args.json.write_text(json.dumps({"tree": str(args.tree.resolve()), "tree_key": tree_key(args.tree.resolve()),
                                         "wall_s": round(wall, 1), "memory_gb": args.memory_gb,
                                         "counts": counts(results), "results": results},
                                        indent=1))
    report(results)
    print(f"\n{wall:.0f} s for {len(results)} cases" + (f"; outcomes in {args.json}" if args.json else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
