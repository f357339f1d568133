"""Does a long generated dance hold up? Closed-loop measures of one dance and its song's beats.

`long_dance_measures(joints, music_beats)` applies to any (T, 24, 3) FK joints at 20 fps
whose first `seed_frames` frames are the seed; everything is measured on the generated frames
[seed_frames, T):
- body speed: the mean root-relative joint speed (m/s) of every full `window_s` window, so a body
  that freezes while its root glides on shows as falling windows;
- smoothness: the speed-weighted cosine between consecutive frame-to-frame velocities of the
  root-relative joints (`velocity_coherence`; 0.91 over a SynthDance seed's own frames, near 0
  or below for a body that trembles: its speed is then jitter, not dance);
- pose spread: per 4-s window, the mean over joints and axes of each root-relative joint
  coordinate's standard deviation over the window (m; `pose_spread`, issue 27's definition),
  median over the windows: how far a body moves through poses (0.03-0.10 m per style over the
  default SynthDance world's dances), near 0 for one that holds a stance however fast it
  trembles; `pose_spread_norm_median_m` is the older measure the results tables before issue 27
  quote (the mean over joints of the norm of each joint's standard deviation: about twice as
  large);
- travel: the horizontal distance of the root joint from where the seed left it (max, final);
- torso tilt: the angle of the pelvis-to-neck line from vertical (degrees; median, 95th
  percentile, max);
- foot slide: the mean horizontal speed (m/s) of a foot over the steps it starts and ends within
  3 cm of the lowest joint (plausibility.feet_on_floor) (a foot on the floor should stand still: sliding feet are
  how a root glides away), with the share of steps a foot is that low;
- pelvis height above the lowest joint (its 5th percentile: a figure lying on the floor has
  its pelvis near the lowest joint), how far the lowest joint sinks below the seed's floor,
  and its vertical drift from the seed's floor either way (max |lowest - seed floor|: a dance
  that floats up counts too);
- beat alignment: BeatAlign (SPEC §5, robustdancer: kinematic beats are the frames whose
  root-relative summed joint speed is the strict minimum of the 7 frames around them,
  sigma 1 frame) against the song's beats, and against the same beats shifted by a random
  0.2-0.8 of the beat period (seeded, `shifts` draws averaged): a dance on the beat scores
  clearly above its shifted score, one that ignores the beat scores about the same; and
  against the song's beats moved by each of LAGS frames (`beat_align_by_lag`), so a dance that
  follows the beat a fixed number of frames late or early shows where its peak is. Given a
  second beat track of the same song (`second_beats`: librosa's default `beat_track` at
  22050 Hz, rd_jax.data.music.librosa_default_beats), its BeatAlign and shifted baseline too,
  both tracks' tempi (60 s over the mean beat period: the whole track's span over its beats)
  and whether they agree within TEMPO_AGREEMENT (5 %).
`passes(measures)` checks them against TARGETS (issue 10's bar for a dance that holds, with the
rollout's corrections on); `robust_passes(measures, style_data, all_off)` against
ROBUST_TARGETS (issue 27's bar for the model's own dance, relative to the style's data numbers
of `style_data_measures`, and for a rollout with every correction off).

`style_data_measures(dataset)` gives a style's own numbers by the same measures, per style of a
preprocessed cache: over its dances, the maximum of each dance's torso tilt median, the median
of each dance's body speed (mean root-relative joint speed over the dance), the median of
each dance's pose spread median and the median of its velocity coherence; `write_data_measures` / `read_data_measures` keep them as a
small JSON (DATA_MEASURES_FILE) beside a model that travels without its cache.
"""
from __future__ import annotations

import json
import pathlib

import numpy as np

from rd_jax import motion, plausibility
from rd_jax.data import files
from rd_jax.errors import DataError, plural
from rd_jax.evaluation import metrics

PELVIS, NECK = 0, 12
BEAT_ORDER = 3        # strict minimum of the 7 frames t-3 .. t+3
BEAT_SIGMA = 1.0      # frames at 20 fps
SHIFT_RANGE = (0.2, 0.8)
SHIFTS, SHIFT_SEED = 8, 0  # draws of the shifted-beat baseline, and their seed
LAGS = tuple(range(-6, 7))  # frames the beats are moved by (later when positive)
POSE_SPREAD_WINDOW_S = 4.0
TEMPO_AGREEMENT = 0.05  # two beat tracks agree on the tempo within this fraction of the protocol's

TARGETS = {
    "window_speed_min_m_s": 0.15,      # every window at least this fast ...
    "window_speed_min_ratio": 0.5,     # ... and at least this fraction of the first window
    "travel_max_m": 5.0,               # root within this horizontal distance of the seed's end
    "torso_tilt_median_deg": 15.0,
    "pelvis_height_p5_m": 0.6,
    "beat_align_margin": 0.05,         # BeatAlign at least the shifted score plus this
}

# Issue 27's bar for the model's own dance (robust_passes): the style's numbers are its data's
# (style_data_measures); the last two apply to the rollout with every correction off.
ROBUST_TARGETS = {
    "tilt_median_over_data_max_deg": 3.0,  # tilt median at most the style's data tilt max plus this
    "torso_tilt_p95_deg": 20.0,            # tilt 95th percentile at most this
    "window_speed_of_data": 0.6,           # every window at least this x the style's data body speed median
    "window_speed_min_ratio": 0.7,         # ... and at least this x the first window
    "pose_spread_of_data": 0.8,            # pose spread at least this x the style's data median
    "travel_max_m": 3.0,                   # root within this horizontal distance of the seed's end
    "pelvis_height_p5_m": 0.7,
    "beat_align_margin": 0.05,             # BeatAlign (protocol's beats) at least shifted + this
    "librosa_beat_align_margin": 0.03,     # ... with librosa's default beat_track, where the tempi agree
    "all_off_travel_max_m": 10.0,          # every correction off: travel at most this
    "all_off_floor_drift_m": 0.3,          # ... and the lowest joint within this of the seed's floor
}
# the data numbers of a style (style_data_measures): dances, and the three the targets use
DATA_KEYS = ("torso_tilt_median_max_deg", "body_speed_median_m_s", "pose_spread_median_m")
DATA_MEASURES_FILE = "data_measures.json"
DATA_MEASURES_VERSION = 1


def root_relative(joints) -> np.ndarray:
    """(T, 24, 3) -> (T, 24, 3) float64 joints relative to the pelvis: the body's own motion."""
    joints = np.asarray(joints, np.float64)
    return joints - joints[:, PELVIS:PELVIS + 1]


def window_speeds(joints, window_frames: int) -> np.ndarray:
    """(T, 24, 3) -> (W,) mean root-relative joint speed (m/s) of each full window of
    `window_frames` frame-to-frame steps; one window of all T - 1 steps when T - 1 is shorter."""
    relative = root_relative(joints)
    speed = np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean(axis=-1) * motion.FPS  # (T - 1,)
    count = len(speed) // window_frames
    if count == 0:
        return np.array([speed.mean()])
    return speed[:count * window_frames].reshape(count, window_frames).mean(axis=1)


def _window_stds(joints, window_frames: int) -> np.ndarray:
    """(T, 24, 3) -> (W, 24, 3) standard deviation of each root-relative joint coordinate over
    each full window of `window_frames` frames (one window of all T when T is shorter)."""
    relative = root_relative(joints)
    size = min(window_frames, len(relative))
    count = len(relative) // size
    return relative[:count * size].reshape(count, size, *relative.shape[1:]).std(axis=1)


def pose_spread(joints, window_frames: int) -> np.ndarray:
    """(T, 24, 3) -> (W,) for each full window of `window_frames` frames (one window of all T
    when T is shorter): the mean over joints and axes of the root-relative joint coordinates'
    standard deviations over the window's frames (m; issue 27's pose spread)."""
    return _window_stds(joints, window_frames).mean(axis=(-2, -1))


def pose_spread_norm(joints, window_frames: int) -> np.ndarray:
    """pose_spread's windows, each the mean over joints of the norm of the joint's (3,)
    standard deviation (m): the measure before issue 27, about twice pose_spread."""
    return np.linalg.norm(_window_stds(joints, window_frames), axis=-1).mean(axis=-1)


def body_speed(joints) -> float:
    """(T, 24, 3) -> the mean root-relative joint speed (m/s) over all T - 1 steps."""
    relative = root_relative(joints)
    return float(np.linalg.norm(np.diff(relative, axis=0), axis=-1).mean() * motion.FPS)


def torso_tilt_deg(joints) -> np.ndarray:
    """(T, 24, 3) -> (T,) angle of the pelvis-to-neck line from vertical, degrees."""
    torso = joints[:, NECK] - joints[:, PELVIS]
    cosine = torso[:, 1] / np.maximum(np.linalg.norm(torso, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


def floor_drift(joints, seed_frames: int) -> float:
    """(T, 24, 3) joints, seed first -> max over the generated frames [seed_frames, T) of
    |lowest joint height - the seed's floor| (m), the floor being the lowest joint height over
    the seed: sinking through the floor and floating above it both count."""
    joints = np.asarray(joints, np.float64)
    lowest = joints[seed_frames:, :, 1].min(axis=1)
    return float(np.abs(lowest - joints[:seed_frames, :, 1].min()).max())


def shifted_beats(beat_frames, num_frames: int, fraction: float) -> np.ndarray:
    """Beat frames moved later by `fraction` of the median beat period, kept inside [0, T)."""
    beats = np.asarray(beat_frames, np.int64)
    period = float(np.median(np.diff(beats))) if len(beats) > 1 else 0.0
    moved = np.round(beats + fraction * period).astype(np.int64)
    return moved[(moved >= 0) & (moved < num_frames)]


def tempo_bpm(beat_frames, fps: float = motion.FPS) -> float | None:
    """The tempo of a beat track: 60 s over its median beat period (None with under 2 beats)."""
    beats = np.unique(np.asarray(beat_frames, np.int64))
    return float(60.0 * fps / np.median(np.diff(beats))) if len(beats) > 1 else None


def mean_tempo_bpm(beat_frames, fps: float = motion.FPS) -> float | None:
    """The tempo of a beat track from its whole span: 60 s over (last - first) / (beats - 1)
    (None with under 2 beats). Finer than tempo_bpm's median of whole-frame periods, which at
    20 fps is off by up to 3 % at 140 BPM: what two detectors' tempi are compared with."""
    beats = np.unique(np.asarray(beat_frames, np.int64))
    return float(60.0 * fps * (len(beats) - 1) / (beats[-1] - beats[0])) if len(beats) > 1 else None


def tempi_agree(tempo, other, tolerance: float = TEMPO_AGREEMENT) -> bool | None:
    """Whether `other` is within `tolerance` of `tempo` (|other - tempo| <= tolerance x tempo);
    None when either is unknown."""
    if tempo is None or other is None:
        return None
    return bool(abs(other - tempo) <= tolerance * tempo)


def shifted_beat_baseline(score, beat_frames, num_frames: int, shifts: int = SHIFTS, seed: int = SHIFT_SEED) -> float:
    """The chance level of a BeatAlign: the mean of `score(beats)` over `shifts` copies of the
    song's beat frames each moved later by a random SHIFT_RANGE fraction of the median beat
    period (shifted_beats; the fractions drawn with numpy's default_rng(seed)). A dance on the
    beat scores clearly above it; one that ignores the beat, or a beat track so dense that any
    motion is near a beat, about the same. score: beat frame indices -> BeatAlign."""
    fractions = np.random.default_rng(seed).uniform(*SHIFT_RANGE, size=shifts)
    return float(np.mean([score(shifted_beats(beat_frames, num_frames, f)) for f in fractions]))


def beat_alignment(joints, beat_frames) -> float:
    """BeatAlign of (T, 24, 3) joints against beat frames (indices into T), robustdancer style."""
    return _alignment_of_kinematic_beats(metrics.kinematic_beats(joints, BEAT_ORDER, root_relative=True),
                                         beat_frames)


def _alignment_of_kinematic_beats(kinematic_beats, beat_frames) -> float:
    """beat_alignment from the dance's (T,) kinematic-beat one-hot, found once for every beat set
    a dance is scored against."""
    onehot = np.zeros(len(kinematic_beats), bool)
    beats = np.asarray(beat_frames, np.int64)
    onehot[beats[(beats >= 0) & (beats < len(kinematic_beats))]] = True
    return metrics.beat_align_motion(onehot, kinematic_beats, BEAT_SIGMA)


def velocity_coherence(joints) -> float:
    """(T, 24, 3) joints -> Σ v_t · v_t+1 / Σ |v_t| |v_t+1| over frames and joints, v the
    root-relative joint velocities: the cosine between consecutive velocities, weighted by how
    fast the joint moves (1: smooth, -1: back and forth every frame; 0 for a still body)."""
    velocity = np.diff(root_relative(joints), axis=0)
    norms = np.sum(np.linalg.norm(velocity[1:], axis=-1) * np.linalg.norm(velocity[:-1], axis=-1))
    return float(np.sum(velocity[1:] * velocity[:-1]) / norms) if norms > 0 else 0.0


def foot_slide(joints) -> tuple[float, float]:
    """(T, 24, 3) joints at 20 fps -> (mean horizontal speed m/s of the feet over the steps they
    start and end on the floor (plausibility.feet_on_floor), 0 when there is none;
    the share of foot-steps that are so)."""
    joints = np.asarray(joints, np.float64)
    feet = joints[:, list(plausibility.FEET)]
    low = plausibility.feet_on_floor(joints) > 0  # (T, 2)
    on_floor = low[1:] & low[:-1]
    speed = np.linalg.norm(np.diff(feet[..., [0, 2]], axis=0), axis=-1) * motion.FPS  # (T-1, 2)
    return (float(speed[on_floor].mean()) if on_floor.any() else 0.0), float(on_floor.mean())


def long_dance_measures(joints, music_beats, seed_frames: int = 40, window_s: float = 20.0,
                        shifts: int = 8, seed: int = 0, second_beats=None) -> dict:
    """(T, 24, 3) joints at 20 fps (seed first) and the song's beat frames (M,) at 20 fps over
    the same T frames (the protocol's detector) -> the measures of the module docstring
    (JSON-ready floats and lists). second_beats: the same song's beat frames from a second
    detector (librosa's default beat_track), scored as music_beats are; None: its measures are
    None."""
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (24, 3):
        raise ValueError(f"joints must be (T, 24, 3), got {joints.shape}")
    if not seed_frames < len(joints) - 1:
        raise ValueError(f"a dance of {plural(len(joints), 'frame')} has no generated part after a "
                         f"{seed_frames}-frame seed")
    if not np.isfinite(joints).all():
        raise ValueError("joints contain NaN or infinite values")
    generated = joints[seed_frames:]

    def local(frames):  # beat frames of the whole dance -> those of its generated part
        frames = np.asarray(frames, np.int64)
        return frames[(frames >= seed_frames) & (frames < len(joints))] - seed_frames

    beats = local(music_beats)

    # speeds of the steps into every generated frame, the first from the seed's last frame
    speeds = window_speeds(joints[seed_frames - 1:], int(round(window_s * motion.FPS)))
    start = joints[seed_frames - 1, PELVIS, [0, 2]]
    distance = np.linalg.norm(generated[:, PELVIS][:, [0, 2]] - start, axis=1)
    tilt = torso_tilt_deg(generated)
    lowest = generated[:, :, 1].min(axis=1)
    seed_floor = joints[:seed_frames, :, 1].min()
    slide, on_floor = foot_slide(joints[seed_frames - 1:])
    kinematic = metrics.kinematic_beats(generated, BEAT_ORDER, root_relative=True)
    spread_frames = int(round(POSE_SPREAD_WINDOW_S * motion.FPS))

    def score(frames):
        return _alignment_of_kinematic_beats(kinematic, frames)

    shifted = shifted_beat_baseline(score, beats, len(generated), shifts, seed)
    second = None if second_beats is None else local(second_beats)
    tempo = mean_tempo_bpm(beats)
    second_tempo = None if second is None else mean_tempo_bpm(second)
    return {
        "seconds": len(joints) / motion.FPS,
        "window_s": window_s,
        "window_speed_m_s": [float(s) for s in speeds],
        "window_speed_min_m_s": float(speeds.min()),
        "window_speed_min_ratio": float(speeds.min() / speeds[0]) if speeds[0] > 0 else 0.0,
        "velocity_coherence": velocity_coherence(joints[seed_frames - 1:]),
        "pose_spread_median_m": float(np.median(pose_spread(generated, spread_frames))),
        "pose_spread_norm_median_m": float(np.median(pose_spread_norm(generated, spread_frames))),
        "seed_pose_spread_m": float(pose_spread(joints[:seed_frames], seed_frames)[0]),
        "seed_speed_m_s": float(window_speeds(joints[:seed_frames], seed_frames)[0]),
        "travel_max_m": float(distance.max()),
        "travel_final_m": float(distance[-1]),
        "torso_tilt_median_deg": float(np.median(tilt)),
        "torso_tilt_p95_deg": float(np.percentile(tilt, 95)),
        "torso_tilt_max_deg": float(tilt.max()),
        "foot_slide_m_s": slide,
        "foot_on_floor_share": on_floor,
        "pelvis_height_p5_m": float(np.percentile(generated[:, PELVIS, 1] - lowest, 5)),
        "sink_below_floor_m": float(max(0.0, seed_floor - lowest.min())),
        "floor_drift_m": floor_drift(joints, seed_frames),
        "beat_align": score(beats),
        "beat_align_shifted": shifted,
        "tempo_bpm": tempo_bpm(beats),
        "beat_align_by_lag": {str(lag): score(beats + lag) for lag in LAGS},
        "music_beats": int(len(beats)),
        "beat_tempo_mean_bpm": tempo,
        "librosa_beat_align": None if second is None else score(second),
        "librosa_beat_align_shifted": (None if second is None
                                       else shifted_beat_baseline(score, second, len(generated), shifts, seed)),
        "librosa_tempo_mean_bpm": second_tempo,
        "librosa_music_beats": None if second is None else int(len(second)),
        "tempi_agree": None if second is None else tempi_agree(tempo, second_tempo),
    }


def passes(measures: dict) -> dict:
    """Each target of TARGETS -> bool for `measures` (long_dance_measures), plus "all"."""
    t = TARGETS
    result = {
        "window_speed": (measures["window_speed_min_m_s"] >= t["window_speed_min_m_s"]
                         and measures["window_speed_min_ratio"] >= t["window_speed_min_ratio"]),
        "travel": measures["travel_max_m"] <= t["travel_max_m"],
        "torso_tilt": measures["torso_tilt_median_deg"] <= t["torso_tilt_median_deg"],
        "pelvis_height": measures["pelvis_height_p5_m"] >= t["pelvis_height_p5_m"],
        "beat_align": measures["beat_align"] >= measures["beat_align_shifted"] + t["beat_align_margin"],
    }
    result["all"] = all(result.values())
    return result


def robust_thresholds(style_data: dict | None) -> dict:
    """The style-relative thresholds of ROBUST_TARGETS for one style's data numbers (an entry of
    style_data_measures; None: unknown) -> {"tilt_median_max_deg", "window_speed_min_m_s",
    "pose_spread_min_m"}, each None without data."""
    t = ROBUST_TARGETS
    if style_data is None:
        return {"tilt_median_max_deg": None, "window_speed_min_m_s": None, "pose_spread_min_m": None}
    return {"tilt_median_max_deg": style_data["torso_tilt_median_max_deg"] + t["tilt_median_over_data_max_deg"],
            "window_speed_min_m_s": t["window_speed_of_data"] * style_data["body_speed_median_m_s"],
            "pose_spread_min_m": t["pose_spread_of_data"] * style_data["pose_spread_median_m"]}


def robust_passes(measures: dict, style_data: dict | None = None, all_off: dict | None = None) -> dict:
    """Each target of ROBUST_TARGETS (issue 27) -> True, False or None for `measures`
    (long_dance_measures of the dance with its rollout's defaults), the dance's style's data
    numbers (`style_data`: an entry of style_data_measures) and the measures of the same dance
    rolled out with every correction off (`all_off`).

    None: not checked: a style-relative target without `style_data`, an all-off target without
    `all_off`, the librosa BeatAlign target without librosa beats, and that target where the two
    detectors' tempi differ by more than TEMPO_AGREEMENT (not applicable: a beat track at another
    tempo says nothing of this dance's beat). "all": False when any target fails; else None when a
    target could not be checked for want of an input (not for disagreeing tempi); else True.
    """
    t, limits = ROBUST_TARGETS, robust_thresholds(style_data)
    m = measures
    result, missing = {}, []

    def check(name, value, ok, needs=None):
        if value is None:
            result[name] = None
            if needs is not None:
                missing.append(name)
        else:
            result[name] = bool(ok(value))

    check("tilt_median", limits["tilt_median_max_deg"],
          lambda limit: m["torso_tilt_median_deg"] <= limit, needs="data")
    check("tilt_p95", m["torso_tilt_p95_deg"], lambda v: v <= t["torso_tilt_p95_deg"])
    check("window_speed_data", limits["window_speed_min_m_s"],
          lambda limit: m["window_speed_min_m_s"] >= limit, needs="data")
    check("window_speed_ratio", m["window_speed_min_ratio"], lambda v: v >= t["window_speed_min_ratio"])
    check("pose_spread", limits["pose_spread_min_m"], lambda limit: m["pose_spread_median_m"] >= limit, needs="data")
    check("travel", m["travel_max_m"], lambda v: v <= t["travel_max_m"])
    check("pelvis_height", m["pelvis_height_p5_m"], lambda v: v >= t["pelvis_height_p5_m"])
    check("beat_align", m["beat_align"], lambda v: v >= m["beat_align_shifted"] + t["beat_align_margin"])
    librosa = m.get("librosa_beat_align")
    if librosa is None:
        check("beat_align_librosa", None, None, needs="librosa beats")
    else:
        check("beat_align_librosa", librosa if m.get("tempi_agree") else None,
              lambda v: v >= m["librosa_beat_align_shifted"] + t["librosa_beat_align_margin"])
    off = all_off or {}
    check("all_off_travel", off.get("travel_max_m"), lambda v: v <= t["all_off_travel_max_m"], needs="all off")
    check("all_off_floor", off.get("floor_drift_m"), lambda v: v <= t["all_off_floor_drift_m"], needs="all off")
    values = list(result.values())
    result["all"] = False if False in values else (None if missing else True)
    return result


def dance_data_measures(joints) -> dict:
    """(T, 24, 3) joints of a data dance at 20 fps -> its torso tilt median (deg), body speed
    (mean root-relative joint speed over the whole dance, m/s), pose spread median (m, the
    4-s windows of long_dance_measures; one window when it is shorter) and velocity coherence."""
    joints = np.asarray(joints, np.float64)
    return {"torso_tilt_median_deg": float(np.median(torso_tilt_deg(joints))),
            "body_speed_m_s": body_speed(joints),
            "pose_spread_median_m": float(np.median(pose_spread(joints, round(POSE_SPREAD_WINDOW_S * motion.FPS)))),
            "velocity_coherence": velocity_coherence(joints)}


def style_data_measures(dataset, splits=None) -> dict:
    """Per style (genre code) of a loaded cache (rd_jax.data.cache.Dataset), over its dances of
    `splits` (None: every split; too-short ones left out): {"dances", "torso_tilt_median_max_deg"
    (the largest of the dances' tilt medians), "body_speed_median_m_s", "pose_spread_median_m",
    "velocity_coherence_median" (the medians over the dances)}, by dance_data_measures."""
    per_style: dict = {}
    for record in dataset.sequences:
        if record.too_short or (splits is not None and record.split not in splits):
            continue
        joints = motion.frames_to_joints(np.asarray(record.frames, np.float64))
        per_style.setdefault(record.genre, []).append(dance_data_measures(joints))
    result = {}
    for style in sorted(per_style):
        dances = per_style[style]
        result[style] = {"dances": len(dances),
                         "torso_tilt_median_max_deg": max(d["torso_tilt_median_deg"] for d in dances),
                         "body_speed_median_m_s": float(np.median([d["body_speed_m_s"] for d in dances])),
                         "pose_spread_median_m": float(np.median([d["pose_spread_median_m"] for d in dances])),
                         "velocity_coherence_median": float(np.median([d["velocity_coherence"] for d in dances]))}
    return result


def cache_data_measures(directory, splits=None) -> dict:
    """style_data_measures of the cache in `directory`, as the payload write_data_measures
    stores: {"version", "cache", "splits" (None: all), "styles"}."""
    from rd_jax.data.cache import load_cache

    return {"version": DATA_MEASURES_VERSION, "cache": str(directory),
            "splits": None if splits is None else list(splits),
            "styles": style_data_measures(load_cache(directory), splits)}


def write_data_measures(path, payload: dict) -> pathlib.Path:
    """Write a cache_data_measures payload as JSON at `path` (atomically) -> path. Beside a
    model (`<workdir>/DATA_MEASURES_FILE`), it gives the style's data numbers without the cache."""
    path = pathlib.Path(path)
    files.atomic_write_json(path, payload)
    return path


def read_data_measures(path) -> dict:
    """A payload written by write_data_measures; DataError naming `path` when it is missing,
    unreadable or not such a payload."""
    path = pathlib.Path(path)
    try:
        payload = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: not found") from None
    except (OSError, ValueError) as error:
        raise DataError(f"{path}: unreadable data measures ({error})") from None

    def well_formed(entry):
        return isinstance(entry, dict) and all(isinstance(entry.get(key), (int, float)) for key in ("dances", *DATA_KEYS))

    styles = payload.get("styles") if isinstance(payload, dict) else None
    if (not isinstance(styles, dict) or payload.get("version") != DATA_MEASURES_VERSION
            or not all(well_formed(entry) for entry in styles.values())):
        raise DataError(f"{path}: not a data measures file of version {DATA_MEASURES_VERSION} "
                        f"(write it with long_dance.write_data_measures)")
    return payload


def _cell(value, spec: str, ok="", width: int = 17) -> str:
    """A right-aligned table cell: the value, marked ok, FAIL or n/a (ok True, False, None; "": unmarked)."""
    text = "-" if value is None else format(value, spec)
    mark = {True: " ok", False: " FAIL", None: " n/a"}.get(ok, "")
    return f"{text + mark:>{width}}"


def format_side_by_side(name: str, defaults: dict, all_off: dict | None, style: str | None,
                        style_data: dict | None, result: dict) -> str:
    """A small table: per measure, the dance with its rollout's defaults, with every correction
    off, the style's data number and the target (ROBUST_TARGETS), each checked cell marked ok or
    FAIL (`result`: robust_passes of the three), then the failed and unchecked targets."""
    t, limits = ROBUST_TARGETS, robust_thresholds(style_data)
    data = style_data or {}
    off = all_off or {}

    def limit(value, spec):
        return "?" if value is None else format(value, spec)

    def beat(m, prefix):
        score, shifted = m.get(f"{prefix}beat_align"), m.get(f"{prefix}beat_align_shifted")
        return None if score is None else f"{score:.3f}/{shifted:.3f}"

    def tempi(m):
        a, b = m.get("beat_tempo_mean_bpm"), m.get("librosa_tempo_mean_bpm")
        return None if a is None else f"{a:.0f}/{'-' if b is None else format(b, '.0f')}"

    rows = [  # label, defaults value, all-off value, format, data value, target, defaults check, all-off check
        ("tilt median (deg)", defaults["torso_tilt_median_deg"], off.get("torso_tilt_median_deg"), ".1f",
         data.get("torso_tilt_median_max_deg"), f"<= data max + {t['tilt_median_over_data_max_deg']:g} = "
         f"{limit(limits['tilt_median_max_deg'], '.1f')}", "tilt_median", None),
        ("tilt p95 (deg)", defaults["torso_tilt_p95_deg"], off.get("torso_tilt_p95_deg"), ".1f", None,
         f"<= {t['torso_tilt_p95_deg']:g}", "tilt_p95", None),
        (f"slowest {defaults['window_s']:g} s (m/s)", defaults["window_speed_min_m_s"], off.get("window_speed_min_m_s"),
         ".2f", data.get("body_speed_median_m_s"),
         f">= {t['window_speed_of_data']:g} x data = {limit(limits['window_speed_min_m_s'], '.2f')}",
         "window_speed_data", None),
        ("slowest / first", defaults["window_speed_min_ratio"], off.get("window_speed_min_ratio"), ".2f", None,
         f">= {t['window_speed_min_ratio']:g}", "window_speed_ratio", None),
        ("pose spread (m)", defaults["pose_spread_median_m"], off.get("pose_spread_median_m"), ".3f",
         data.get("pose_spread_median_m"),
         f">= {t['pose_spread_of_data']:g} x data = {limit(limits['pose_spread_min_m'], '.3f')}", "pose_spread", None),
        # no target: a body can meet the speed targets by trembling (coherence near -1), which this shows
        ("velocity coherence", defaults.get("velocity_coherence"), off.get("velocity_coherence"), ".2f",
         data.get("velocity_coherence_median"), "(no target; smooth motion is near the data's)", None, None),
        ("travel max (m)", defaults["travel_max_m"], off.get("travel_max_m"), ".1f", None,
         f"<= {t['travel_max_m']:g}; all off <= {t['all_off_travel_max_m']:g}", "travel", "all_off_travel"),
        ("pelvis p5 (m)", defaults["pelvis_height_p5_m"], off.get("pelvis_height_p5_m"), ".2f", None,
         f">= {t['pelvis_height_p5_m']:g}", "pelvis_height", None),
        ("floor drift (m)", defaults["floor_drift_m"], off.get("floor_drift_m"), ".2f", None,
         f"all off <= {t['all_off_floor_drift_m']:g}", None, "all_off_floor"),
        ("BeatAlign/shifted", beat(defaults, ""), beat(off, ""), "s", None,
         f">= shifted + {t['beat_align_margin']:g}", "beat_align", None),
        ("librosa BeatAlign/sh.", beat(defaults, "librosa_"), beat(off, "librosa_"), "s", None,
         f">= shifted + {t['librosa_beat_align_margin']:g} where tempi agree", "beat_align_librosa", None),
        ("tempo protocol/librosa", tempi(defaults), tempi(off), "s", None,
         f"agree within {TEMPO_AGREEMENT:.0%}", None, None),
    ]
    data_header = f"data {style}" if style else "data"
    lines = [name, f"  {'measure':<23}{'defaults':>17}{'all off':>17}{data_header:>10}  target"]
    for label, value, off_value, spec, data_value, target, check, off_check in rows:
        lines.append(f"  {label:<23}{_cell(value, spec, result.get(check) if check else '')}"
                     f"{_cell(off_value, spec, result.get(off_check) if off_check else '')}"
                     f"{_cell(data_value, spec, width=10)}  {target}")
    failed = [key for key, ok in result.items() if ok is False and key != "all"]
    unchecked = [key for key, ok in result.items() if ok is None and key != "all"]
    notes = []
    if result.get("beat_align_librosa") is None and defaults.get("tempi_agree") is False:
        notes.append(f"librosa BeatAlign n/a: the detectors' tempi differ by more than {TEMPO_AGREEMENT:.0%}")
    if style_data is None:
        notes.append(f"no data numbers for style {style}: its style-relative targets are not checked")
    verdict = ("every target met" if result.get("all") else
               ("fails " + ", ".join(failed)) if failed else "no target failed")
    if unchecked:
        verdict += "; n/a or not checked: " + ", ".join(unchecked)
    lines.append("  -> " + verdict)
    lines += [f"  ({note})" for note in notes]
    return "\n".join(lines)


def format_measures(name: str, m: dict) -> str:
    """One readable line of the measures, with the failed targets named."""
    failed = [key for key, ok in passes(m).items() if not ok and key != "all"]
    speeds = " ".join(f"{s:.2f}" for s in m["window_speed_m_s"])
    return (f"{name}: body speed per {m['window_s']:g} s [{speeds}] m/s (min ratio {m['window_speed_min_ratio']:.2f}), "
            f"travel max {m['travel_max_m']:.1f} m final {m['travel_final_m']:.1f} m, tilt median "
            f"{m['torso_tilt_median_deg']:.0f} p95 {m['torso_tilt_p95_deg']:.0f} max "
            f"{m['torso_tilt_max_deg']:.0f} deg, "
            f"pelvis p5 {m['pelvis_height_p5_m']:.2f} m, sink {m['sink_below_floor_m']:.2f} m, floor drift "
            f"{m['floor_drift_m']:.2f} m, BeatAlign "
            f"{m['beat_align']:.3f} vs shifted {m['beat_align_shifted']:.3f} (tempo "
            f"{'n/a' if m.get('tempo_bpm') is None else format(m['tempo_bpm'], '.0f')} BPM), coherence "
            f"{m['velocity_coherence']:.2f}, pose spread {m['pose_spread_median_m']:.3f} m -> "
            + ("all targets met" if not failed else "fails " + ", ".join(failed)))
