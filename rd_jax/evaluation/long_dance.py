"""Does a long generated dance hold up? Closed-loop measures of one dance and its song's beats.

`long_dance_measures(joints, music_beats)` applies to any (T, 24, 3) FK joints at 20 fps
whose first `seed_frames` frames are the seed; everything is measured on the generated frames
[seed_frames, T):
- body speed: the mean root-relative joint speed (m/s) of every full `window_s` window, so a body
  that freezes while its root glides on shows as falling windows;
- smoothness: the speed-weighted cosine between consecutive frame-to-frame velocities of the
  root-relative joints (`velocity_coherence`; 0.91 over a SynthDance seed's own frames, near 0
  or below for a body that trembles: its speed is then jitter, not dance);
- pose spread: per 4-s window, the mean over joints of the norm of each root-relative joint's
  standard deviation over the window (m; `pose_spread`), median over the windows: how far a
  body moves through poses (0.16 m over SynthDance's dances), near 0 for one that holds a
  stance however fast it trembles;
- travel: the horizontal distance of the root joint from where the seed left it (max, final);
- torso tilt: the angle of the pelvis-to-neck line from vertical (degrees; median, max);
- foot slide: the mean horizontal speed (m/s) of a foot over the steps it starts and ends within
  3 cm of the lowest joint (plausibility.feet_on_floor) (a foot on the floor should stand still: sliding feet are
  how a root glides away), with the share of steps a foot is that low;
- pelvis height above the lowest joint (its 5th percentile: a figure lying on the floor has
  its pelvis near the lowest joint) and how far the lowest joint sinks below the seed's floor;
- beat alignment: BeatAlign (SPEC §5, robustdancer: kinematic beats are the frames whose
  root-relative summed joint speed is the strict minimum of the 7 frames around them,
  sigma 1 frame) against the song's beats, and against the same beats shifted by a random
  0.2-0.8 of the beat period (seeded, `shifts` draws averaged): a dance on the beat scores
  clearly above its shifted score, one that ignores the beat scores about the same; and
  against the song's beats moved by each of LAGS frames (`beat_align_by_lag`), so a dance that
  follows the beat a fixed number of frames late or early shows where its peak is.
`passes(measures)` checks them against TARGETS (issue 10's bar for a dance that holds).
"""
from __future__ import annotations

import numpy as np

from rd_jax import motion, plausibility
from rd_jax.errors import plural
from rd_jax.evaluation import metrics

PELVIS, NECK = 0, 12
BEAT_ORDER = 3        # strict minimum of the 7 frames t-3 .. t+3
BEAT_SIGMA = 1.0      # frames at 20 fps
SHIFT_RANGE = (0.2, 0.8)
SHIFTS, SHIFT_SEED = 8, 0  # draws of the shifted-beat baseline, and their seed
LAGS = tuple(range(-6, 7))  # frames the beats are moved by (later when positive)
POSE_SPREAD_WINDOW_S = 4.0

TARGETS = {
    "window_speed_min_m_s": 0.15,      # every window at least this fast ...
    "window_speed_min_ratio": 0.5,     # ... and at least this fraction of the first window
    "travel_max_m": 5.0,               # root within this horizontal distance of the seed's end
    "torso_tilt_median_deg": 15.0,
    "pelvis_height_p5_m": 0.6,
    "beat_align_margin": 0.05,         # BeatAlign at least the shifted score plus this
}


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


def pose_spread(joints, window_frames: int) -> np.ndarray:
    """(T, 24, 3) -> (W,) for each full window of `window_frames` frames (one window of all T
    when T is shorter): the mean over joints of the norm of the root-relative joint's standard
    deviation over the window's frames (m)."""
    relative = root_relative(joints)
    size = min(window_frames, len(relative))
    count = len(relative) // size
    windows = relative[:count * size].reshape(count, size, *relative.shape[1:])
    return np.linalg.norm(windows.std(axis=1), axis=-1).mean(axis=-1)


def torso_tilt_deg(joints) -> np.ndarray:
    """(T, 24, 3) -> (T,) angle of the pelvis-to-neck line from vertical, degrees."""
    torso = joints[:, NECK] - joints[:, PELVIS]
    cosine = torso[:, 1] / np.maximum(np.linalg.norm(torso, axis=1), 1e-12)
    return np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))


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
                        shifts: int = 8, seed: int = 0) -> dict:
    """(T, 24, 3) joints at 20 fps (seed first) and the song's beat frames (M,) at 20 fps over
    the same T frames -> the measures of the module docstring (JSON-ready floats and lists)."""
    joints = np.asarray(joints, np.float64)
    if joints.ndim != 3 or joints.shape[1:] != (24, 3):
        raise ValueError(f"joints must be (T, 24, 3), got {joints.shape}")
    if not seed_frames < len(joints) - 1:
        raise ValueError(f"a dance of {plural(len(joints), 'frame')} has no generated part after a "
                         f"{seed_frames}-frame seed")
    if not np.isfinite(joints).all():
        raise ValueError("joints contain NaN or infinite values")
    generated = joints[seed_frames:]
    beats = np.asarray(music_beats, np.int64)
    beats = beats[(beats >= seed_frames) & (beats < len(joints))] - seed_frames

    # speeds of the steps into every generated frame, the first from the seed's last frame
    speeds = window_speeds(joints[seed_frames - 1:], int(round(window_s * motion.FPS)))
    start = joints[seed_frames - 1, PELVIS, [0, 2]]
    distance = np.linalg.norm(generated[:, PELVIS][:, [0, 2]] - start, axis=1)
    tilt = torso_tilt_deg(generated)
    lowest = generated[:, :, 1].min(axis=1)
    seed_floor = joints[:seed_frames, :, 1].min()
    slide, on_floor = foot_slide(joints[seed_frames - 1:])
    kinematic = metrics.kinematic_beats(generated, BEAT_ORDER, root_relative=True)
    shifted = shifted_beat_baseline(lambda frames: _alignment_of_kinematic_beats(kinematic, frames), beats,
                                    len(generated), shifts, seed)
    return {
        "seconds": len(joints) / motion.FPS,
        "window_s": window_s,
        "window_speed_m_s": [float(s) for s in speeds],
        "window_speed_min_m_s": float(speeds.min()),
        "window_speed_min_ratio": float(speeds.min() / speeds[0]) if speeds[0] > 0 else 0.0,
        "velocity_coherence": velocity_coherence(joints[seed_frames - 1:]),
        "pose_spread_median_m": float(np.median(pose_spread(generated, int(round(POSE_SPREAD_WINDOW_S * motion.FPS))))),
        "seed_pose_spread_m": float(pose_spread(joints[:seed_frames], seed_frames)[0]),
        "seed_speed_m_s": float(window_speeds(joints[:seed_frames], seed_frames)[0]),
        "travel_max_m": float(distance.max()),
        "travel_final_m": float(distance[-1]),
        "torso_tilt_median_deg": float(np.median(tilt)),
        "torso_tilt_max_deg": float(tilt.max()),
        "foot_slide_m_s": slide,
        "foot_on_floor_share": on_floor,
        "pelvis_height_p5_m": float(np.percentile(generated[:, PELVIS, 1] - lowest, 5)),
        "sink_below_floor_m": float(max(0.0, seed_floor - lowest.min())),
        "beat_align": _alignment_of_kinematic_beats(kinematic, beats),
        "beat_align_shifted": shifted,
        "tempo_bpm": tempo_bpm(beats),
        "beat_align_by_lag": {str(lag): _alignment_of_kinematic_beats(kinematic, beats + lag) for lag in LAGS},
        "music_beats": int(len(beats)),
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


def format_measures(name: str, m: dict) -> str:
    """One readable line of the measures, with the failed targets named."""
    failed = [key for key, ok in passes(m).items() if not ok and key != "all"]
    speeds = " ".join(f"{s:.2f}" for s in m["window_speed_m_s"])
    return (f"{name}: body speed per {m['window_s']:g} s [{speeds}] m/s (min ratio {m['window_speed_min_ratio']:.2f}), "
            f"travel max {m['travel_max_m']:.1f} m final {m['travel_final_m']:.1f} m, tilt median "
            f"{m['torso_tilt_median_deg']:.0f} max {m['torso_tilt_max_deg']:.0f} deg, pelvis p5 "
            f"{m['pelvis_height_p5_m']:.2f} m, sink {m['sink_below_floor_m']:.2f} m, BeatAlign "
            f"{m['beat_align']:.3f} vs shifted {m['beat_align_shifted']:.3f} (tempo "
            f"{'n/a' if m.get('tempo_bpm') is None else format(m['tempo_bpm'], '.0f')} BPM), coherence "
            f"{m['velocity_coherence']:.2f}, pose spread {m['pose_spread_median_m']:.3f} m -> "
            + ("all targets met" if not failed else "fails " + ", ".join(failed)))
