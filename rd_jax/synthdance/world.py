"""Plan and write a SynthDance world in the AIST++ layout.

Layout written under `<out>/`:
  aist/motions/<seq>.pkl                 SMPL poses at 60 fps (rd_jax.data.aist.write_motion_pkl)
  aist/splits/crossmodal_{train,val,test}.txt, aist/ignore_list.txt (empty)
  music/<music_id>.wav                   16-bit mono at 22050 Hz
  music/<music_id>.beats.json            bpm, first beat and every beat time (seconds)
  synthdance.json                        manifest: every piece and dance with style, split,
                                         paired flag, tempo and beat times
  README.md                              what the files are and which dances are paired

Paired and unpaired dances. Music and dances are generated independently: an unpaired dance
(situation `sFM` in its name) dances to its own tempo, drawn from its style's tempo range,
with its own beat phase; the music id in its name only says which piece of its style it is
filed under (the split follows it). A paired dance (situation `sBM`) follows the beat grid of
the piece named in it: same tempo, beat k of the dance at the piece's beat k, frame 0 at music
time 0, as long as the piece. `synthdance.json` lists the `paired` flag for every sequence.

Splits: the test split holds the dances filed under each style's AIST++ test piece (SPEC
§1.1), so test music is disjoint from train and val music; val holds one or two dances per
style on training pieces.
"""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile
import warnings
from dataclasses import asdict, dataclass

import numpy as np

from rd_jax.data import aist
from rd_jax.errors import DataError
from rd_jax.progress import progress_bar
from rd_jax.synthdance import moves
from rd_jax.synthdance.music import AUDIO_SR, beat_times, synthesize_piece
from rd_jax.synthdance.styles import STYLE_ORDER, STYLES, TEST_MUSIC, DanceStyle

MOTION_FPS = 60
PIECE_SECONDS = (24.0, 36.0)
DANCE_SECONDS = (14.0, 22.0)
TEST_UNPAIRED_SECONDS = 24.0    # long enough for the 22 s robustdancer scoring window
DANCERS_PER_STYLE = 3
POSE_JITTER_RAD = 0.015         # per repeat of a phrase: repeats are close, not identical
MAX_FIRST_BEAT_S = 0.5
# Dances per style besides the two test dances, at least: a val dance and a paired and an
# unpaired training dance. Any --minutes that asks for fewer plans this smallest world.
MIN_OTHER_DANCES = 3
# How many more dances per style size_warning tries when looking for a trainable world.
TRAINABLE_SEARCH = 20


@dataclass(frozen=True)
class PiecePlan:
    music_id: str
    style: str
    split: str
    bpm: float
    duration_s: float
    first_beat_s: float
    transpose: int


@dataclass(frozen=True)
class DancePlan:
    name: str
    style: str
    split: str
    paired: bool
    music_id: str
    bpm: float
    first_beat_s: float
    duration_s: float
    dancer: int
    choreography: int


@dataclass(frozen=True)
class WorldPlan:
    seed: int
    styles: tuple
    pieces: tuple
    dances: tuple


def _rng(seed: int, *keys: int) -> np.random.Generator:
    """An independent stream per (seed, keys): one item's draws never shift another's."""
    return np.random.default_rng([seed, *keys])


def _requested_other_dances(minutes_per_style: float) -> int:
    """Dances per style besides its two test dances that `minutes_per_style` asks for."""
    return int(round((minutes_per_style * 60 - 2 * TEST_UNPAIRED_SECONDS) / np.mean(DANCE_SECONDS)))


def _other_dances(minutes_per_style: float) -> int:
    """Dances per style besides its two test dances: as asked, at least MIN_OTHER_DANCES."""
    return max(MIN_OTHER_DANCES, _requested_other_dances(minutes_per_style))


def _minutes_for(other_dances: int) -> float:
    """The --minutes per style that plans `other_dances` dances besides the two test dances."""
    return (2 * TEST_UNPAIRED_SECONDS + other_dances * float(np.mean(DANCE_SECONDS))) / 60


def plan_world(num_styles: int = 4, minutes_per_style: float = 2.5, seed: int = 0) -> WorldPlan:
    """Decide every piece and dance (names, splits, tempi, lengths) without rendering any."""
    if not 1 <= num_styles <= len(STYLE_ORDER):
        raise ValueError(f"num_styles must be in 1..{len(STYLE_ORDER)}, got {num_styles}")
    if not minutes_per_style > 0:
        raise ValueError(f"minutes_per_style must be positive, got {minutes_per_style}")
    codes = STYLE_ORDER[:num_styles]
    pieces, dances = [], []
    for code in codes:
        style = STYLES[code]
        genre = aist.genre_index(code)
        rng = _rng(seed, genre, 0)
        style_pieces = []
        for music_id in style.music_ids:
            split = "test" if music_id == TEST_MUSIC[code] else "train"
            style_pieces.append(PiecePlan(
                music_id, code, split, aist.music_tempo(music_id),
                round(float(rng.uniform(*PIECE_SECONDS)), 3),
                round(float(rng.uniform(0.05, MAX_FIRST_BEAT_S)), 4), int(rng.integers(-2, 3))))
        pieces.extend(style_pieces)
        test_piece = next(p for p in style_pieces if p.split == "test")
        train_pieces = [p for p in style_pieces if p.split == "train"]
        roles = [("test", True, test_piece), ("test", False, test_piece)]
        others = _other_dances(minutes_per_style)
        val_count = 2 if others >= 5 else 1
        paired_train = min(len(train_pieces), max(1, (others - val_count) // 3))
        # val: one unpaired dance, plus a paired one when there are enough dances
        for paired in (False, True)[:val_count]:
            roles.append(("val", paired, train_pieces[int(rng.integers(len(train_pieces)))]))
        # train: paired dances on distinct pieces first, then unpaired ones
        for index in range(others - val_count):
            paired = index < paired_train
            piece = train_pieces[index] if paired else train_pieces[int(rng.integers(len(train_pieces)))]
            roles.append(("train", paired, piece))
        for choreography, (split, paired, piece) in enumerate(roles, start=1):
            dancer = genre * DANCERS_PER_STYLE + 1 + int(rng.integers(DANCERS_PER_STYLE))
            if paired:
                bpm, first_beat = piece.bpm, piece.first_beat_s
                duration = piece.duration_s if split == "test" else min(piece.duration_s, float(rng.uniform(*DANCE_SECONDS)))
            else:
                bpm = round(float(rng.uniform(*style.tempo_range)), 3)
                first_beat = round(float(rng.uniform(0.0, 60.0 / bpm)), 4)
                duration = TEST_UNPAIRED_SECONDS if split == "test" else float(rng.uniform(*DANCE_SECONDS))
            situation = "sBM" if paired else "sFM"
            name = f"g{code}_{situation}_cAll_d{dancer:02d}_{piece.music_id}_ch{choreography:02d}"
            dances.append(DancePlan(name, code, split, paired, piece.music_id, bpm, first_beat,
                                    round(duration, 3), dancer, choreography))
    return WorldPlan(seed, codes, tuple(pieces), tuple(dances))


def training_refusal(plan: WorldPlan) -> str | None:
    """Why `train` would refuse this world, or None: the training Sampler's checks (unpaired,
    its default window and history) on the planned train and val splits and music."""
    from rd_jax.data.cache import planned_dataset
    from rd_jax.data.sampler import training_sampler

    dataset = planned_dataset([(d.name, d.split, d.duration_s) for d in plan.dances],
                              {p.music_id: p.duration_s for p in plan.pieces})
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # short sequences: `train` says which it skips
            training_sampler(dataset, batch_size=1, seed=0)
    except DataError as error:
        return str(error)
    return None


def size_warning(plan: WorldPlan, minutes_per_style: float) -> str | None:
    """What is wrong with the size of `plan`, planned for `minutes_per_style`, in one line, or
    None: minutes below the smallest world (which is planned instead), or a world `train`
    would refuse, with the --minutes of the next larger world of its seed that it accepts."""
    problems = []
    if _requested_other_dances(minutes_per_style) < MIN_OTHER_DANCES:
        problems.append(f"--minutes {minutes_per_style:g} is below the smallest SynthDance world, about "
                        f"{_minutes_for(MIN_OTHER_DANCES):g} minutes per style (2 test dances and "
                        f"{MIN_OTHER_DANCES} others), which is written instead")
    refusal = training_refusal(plan)
    if refusal is not None:
        others = _other_dances(minutes_per_style)
        trainable = next((more for more in range(others + 1, others + 1 + TRAINABLE_SEARCH)
                          if training_refusal(plan_world(len(plan.styles), _minutes_for(more), plan.seed)) is None),
                         None)
        advice = ("" if trainable is None else
                  f"; --minutes {_minutes_for(trainable):g} gives a world it accepts with seed {plan.seed}")
        problems.append(f"`train` will refuse this world ({refusal}){advice}")
    return "; ".join(problems) or None


@dataclass(frozen=True)
class Dancer:
    """Personal traits shared by all dances of one dancer."""

    amplitude: float
    easing_offset: float
    stance_offset: tuple      # (knee bend, width, chest lean) added to the style's stance
    smpl_scaling: float


def dancer_traits(seed: int, dancer: int) -> Dancer:
    rng = _rng(seed, 1000 + dancer)
    return Dancer(float(rng.uniform(0.85, 1.15)), float(rng.uniform(-0.2, 0.2)),
                  tuple(float(x) for x in rng.uniform(-0.05, 0.05, 3)),
                  float(rng.uniform(88.0, 100.0)))  # AIST++ stores trans in about cm


def choreograph(style: DanceStyle, dancer: Dancer, rng: np.random.Generator) -> dict:
    """The distinct phrases of a dance: letter of style.phrase_pattern -> PhraseKeys.

    Each phrase takes one move per body part from the style's vocabulary; consecutive letters
    differ in at least their leg or arm move, so A and B look different.
    """
    stance = moves.Stance(*(base + offset for base, offset in
                            zip((style.stance.knee_bend, style.stance.width, style.stance.chest_lean),
                                dancer.stance_offset)))
    phrases, previous = {}, None
    for letter in dict.fromkeys(style.phrase_pattern):
        while True:
            choice = {part: str(rng.choice(names)) for part, names in style.vocabulary.items()}
            if previous is None or (choice["legs"], choice["arms"]) != (previous["legs"], previous["arms"]):
                break
        amounts = {part: dancer.amplitude * float(rng.uniform(*style.amount_range)) for part in choice}
        phrases[letter] = moves.compose_phrase(stance, choice, amounts, rng)
        previous = choice
    return phrases


def dance_keys(style: DanceStyle, phrases: dict, bpm: float, first_beat_s: float,
               duration_s: float, rng: np.random.Generator):
    """Beat-keyed channels covering [0, duration_s]: the phrase pattern repeated from beat 0.

    Returns key_times (K,), poses (K, 24, 3), yaw (K,), travel (K, 2): one key per beat,
    from the last beat at or before time 0 to the first beat after duration_s.
    """
    period = 60.0 / bpm
    first_beat = -int(np.floor(first_beat_s / period)) - 1
    last_beat = int(np.ceil((duration_s - first_beat_s) / period)) + 1
    beats = np.arange(first_beat, last_beat + 1)
    pattern = style.phrase_pattern
    phrase_range = range(first_beat // moves.BEATS_PER_PHRASE, last_beat // moves.BEATS_PER_PHRASE + 1)

    def net_change(phrase):
        keys = phrases[pattern[phrase % len(pattern)]]
        return keys.yaw[-1], keys.travel[-1]

    # yaw and travel carry over phrase boundaries: phrase 0 starts at zero, later phrases add
    # the net change of the ones before, earlier phrases subtract their own
    base_yaw, base_travel = {0: 0.0}, {0: np.zeros(2)}
    for phrase in range(1, phrase_range[-1] + 1):
        yaw, travel = net_change(phrase - 1)
        base_yaw[phrase], base_travel[phrase] = base_yaw[phrase - 1] + yaw, base_travel[phrase - 1] + travel
    for phrase in range(-1, phrase_range[0] - 1, -1):
        yaw, travel = net_change(phrase)
        base_yaw[phrase], base_travel[phrase] = base_yaw[phrase + 1] - yaw, base_travel[phrase + 1] - travel
    jitter = {phrase: rng.normal(0.0, POSE_JITTER_RAD, (moves.BEATS_PER_PHRASE, 24, 3))
              for phrase in phrase_range}
    poses, yaw, travel = [], [], []
    for beat in beats:
        phrase, position = divmod(int(beat), moves.BEATS_PER_PHRASE)
        keys = phrases[pattern[phrase % len(pattern)]]
        poses.append(keys.poses[position] + jitter[phrase][position])
        yaw.append(base_yaw[phrase] + keys.yaw[position])
        travel.append(base_travel[phrase] + keys.travel[position])
    poses = moves.clip_to_joint_limits(np.stack(poses))
    return first_beat_s + period * beats, poses, np.array(yaw), np.stack(travel)


def render_dance_plan(plan: DancePlan, seed: int):
    """(smpl_poses (N, 72) float32, translation (N, 3) float32 metres, smpl_scaling) at 60 fps."""
    style = STYLES[plan.style]
    dancer = dancer_traits(seed, plan.dancer)
    rng = _rng(seed, aist.genre_index(plan.style), 1, plan.choreography)
    phrases = choreograph(style, dancer, rng)
    key_times, poses, yaw, travel = dance_keys(style, phrases, plan.bpm, plan.first_beat_s,
                                               plan.duration_s, rng)
    heading = rng.uniform(-0.5, 0.5)
    start = rng.uniform(-0.3, 0.3, 2)
    num_frames = int(round(plan.duration_s * MOTION_FPS))
    smpl_poses, translation = moves.render_dance(key_times, poses, yaw + heading, travel + start,
                                                 num_frames, MOTION_FPS,
                                                 style.easing_power + dancer.easing_offset)
    return smpl_poses, translation, dancer.smpl_scaling


def render_piece_plan(plan: PiecePlan, seed: int):
    """(samples (N,) float32 at AUDIO_SR, beat_times (B,) seconds)."""
    rng = _rng(seed, aist.genre_index(plan.style), 2, int(plan.music_id[3:]))
    return synthesize_piece(STYLES[plan.style].music, plan.bpm, plan.duration_s,
                            plan.first_beat_s, plan.transpose, rng)


def _write_json(path: pathlib.Path, payload) -> None:
    path.write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n")


def _readme(plan: WorldPlan) -> str:
    paired = [d.name for d in plan.dances if d.paired]
    return (
        "# SynthDance\n\n"
        f"Procedural dance-and-music world, seed {plan.seed}, styles {', '.join(plan.styles)}, "
        "written in the AIST++ layout by `python -m rd_jax synthdance`.\n\n"
        "- `aist/motions/*.pkl`: SMPL poses at 60 fps; `aist/splits/`: crossmodal splits "
        "(test = the AIST++ test music of each genre); `aist/ignore_list.txt`: empty.\n"
        "- `music/<id>.wav`: 16-bit mono at 22050 Hz; `music/<id>.beats.json`: its beat times.\n"
        "- `synthdance.json`: every piece and dance with style, split, tempo, beat times and "
        "the `paired` flag.\n\n"
        "Unpaired dances (situation `sFM`) keep their own tempo and beat phase; the music id in "
        "their name only files them under a piece of their style. Paired dances (situation "
        "`sBM`) follow the named piece's beat grid from frame 0 (music time 0):\n\n"
        + "".join(f"- {name}\n" for name in paired))


def write_world(out_dir, num_styles: int = 4, minutes_per_style: float = 2.5, seed: int = 0,
                overwrite: bool = False, progress: bool = True) -> WorldPlan:
    """Generate and write the world to `out_dir` (layout in the module docstring).

    Everything is written to a temporary sibling directory that replaces `out_dir` only when
    complete, so an interrupted run leaves no half-written dataset. An existing non-empty
    `out_dir` is an error unless `overwrite`. A world smaller than asked for, or one `train`
    would refuse, gives a warning first (size_warning).
    """
    out_dir = pathlib.Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise FileExistsError(f"{out_dir}: exists and is not a directory")
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise FileExistsError(f"{out_dir}: directory is not empty (pass overwrite to replace it)")
    plan = plan_world(num_styles, minutes_per_style, seed)
    problem = size_warning(plan, minutes_per_style)
    if problem is not None:
        warnings.warn(problem)
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    except OSError as error:  # the world is staged beside its place: say where it cannot go
        raise DataError(f"{out_dir}: cannot write a world there ({error.strerror or error})") from None
    try:
        _write_into(staging, plan, progress)
        if out_dir.exists():
            trash = pathlib.Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old.", dir=out_dir.parent))
            os.replace(out_dir, trash / "old")
            os.replace(staging, out_dir)
            shutil.rmtree(trash)
        else:
            os.replace(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return plan


def _write_into(root: pathlib.Path, plan: WorldPlan, progress: bool) -> None:
    import soundfile

    motions, splits, music = root / "aist" / "motions", root / "aist" / "splits", root / "music"
    for folder in (motions, splits, music):
        folder.mkdir(parents=True)
    manifest = {"seed": plan.seed, "styles": list(plan.styles), "motion_fps": MOTION_FPS,
                "audio_sr": AUDIO_SR, "pieces": {}, "sequences": {}}
    items = [("piece", p) for p in plan.pieces] + [("dance", d) for d in plan.dances]
    for kind, item in progress_bar(items, enabled=progress, desc="synthdance", unit="item"):
        if kind == "piece":
            samples, beats = render_piece_plan(item, plan.seed)
            soundfile.write(music / f"{item.music_id}.wav", samples, AUDIO_SR, subtype="PCM_16")
            record = {**asdict(item), "beat_times_s": [round(float(t), 6) for t in beats]}
            _write_json(music / f"{item.music_id}.beats.json", record)
            manifest["pieces"][item.music_id] = record
        else:
            poses, translation, scaling = render_dance_plan(item, plan.seed)
            aist.write_motion_pkl(motions / f"{item.name}.pkl", poses, translation, scaling)
            beats = beat_times(item.bpm, item.first_beat_s, item.duration_s)
            manifest["sequences"][item.name] = {
                **asdict(item), "num_frames": len(poses),
                "beat_times_s": [round(float(t), 6) for t in beats]}
    for split in ("train", "val", "test"):
        names = [d.name for d in plan.dances if d.split == split]
        (splits / f"crossmodal_{split}.txt").write_text("".join(f"{name}\n" for name in names))
    (root / "aist" / "ignore_list.txt").write_text("")
    _write_json(root / "synthdance.json", manifest)
    (root / "README.md").write_text(_readme(plan))
