"""Per-frame labels (SPEC §1.2): foot contacts, motion beats, pooling to 20 fps, mirroring.

Contacts and beats are computed at the 60 fps source rate on FK joints, then OR-pooled over
each group of three source frames so that no 60 fps event is lost by the decimation.
"""
from __future__ import annotations

import numpy as np

from rd_jax import motion, skeleton

LEFT_ANKLE, RIGHT_ANKLE = 7, 8
CONTACT_THRESHOLD_M_S = 0.6  # 1 cm per 1/60 s, the release's threshold expressed in m/s
SAVGOL_WINDOW, SAVGOL_ORDER = 9, 2
BEAT_MIN_SEPARATION_S = 0.05  # a beat is the lowest speed within +-50 ms
BEAT_MAX_RATIO = 0.7          # ... and at most 70 % of the speed peak that preceded it
BEAT_MIN_DROP_M_S = 0.1       # ... which it undercuts by at least this much (summed over joints)


def _frame_speed(positions, fps: float):
    """(T, ..., 3) positions -> (T, ...) speed in m/s from central differences (one-sided at ends)."""
    return np.linalg.norm(np.gradient(positions, axis=0), axis=-1) * fps


def foot_contacts(joints, fps: float = 60.0, threshold_m_s: float = CONTACT_THRESHOLD_M_S):
    """(T, 24, 3) FK joints -> (T, 2) bool contacts of the (left, right) ankle.

    Ankle speed per frame, Savitzky-Golay smoothed (window 9, order 2; shorter odd windows for
    clips under 9 frames), contact where the smoothed speed is below the threshold. A single
    frame has no speed: no contact (as motion_beats finds no beat in a clip too short for one).
    """
    joints = np.asarray(joints, dtype=np.float64)
    if len(joints) < 2:
        return np.zeros((len(joints), 2), dtype=bool)
    speed = _frame_speed(joints[:, [LEFT_ANKLE, RIGHT_ANKLE]], fps)
    window = min(SAVGOL_WINDOW, len(speed) if len(speed) % 2 else len(speed) - 1)
    if window > SAVGOL_ORDER:
        from scipy.signal import savgol_filter  # here: scipy.signal's import takes a second or two

        speed = savgol_filter(speed, window, SAVGOL_ORDER, axis=0)
    return speed < threshold_m_s


def motion_beats(joints, fps: float = 60.0):
    """(T, 24, 3) FK joints -> (T,) bool motion beats.

    The rule (kinematic beats as decelerations that come to rest, after Ho et al. 2013):
      1. envelope s_t = sum over the 24 joints of the joint speed (central differences, m/s);
      2. candidates: frames where s_t is strictly below both neighbours and is the minimum of
         s over t +- round(0.05 s * fps) frames (first and last frame never qualify);
      3. the preceding peak p_t = max of s from the previous candidate (or the start) to t;
         a candidate is a beat when s_t <= 0.7 p_t and p_t - s_t >= 0.1 m/s (0.7 gives about
         2.4 beats per second on the golden test motions, near typical music tempi).
    A motion that slows to a stop on frame k therefore has a beat exactly on frame k.
    """
    joints = np.asarray(joints, dtype=np.float64)
    num_frames = len(joints)
    beats = np.zeros(num_frames, dtype=bool)
    if num_frames < 3:
        return beats
    envelope = _frame_speed(joints, fps).sum(axis=-1)
    radius = max(1, int(round(BEAT_MIN_SEPARATION_S * fps)))
    padded = np.pad(envelope, radius, mode="edge")
    window_min = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1).min(axis=-1)
    inner = envelope[1:-1]
    strict = (inner < envelope[:-2]) & (inner < envelope[2:]) & (inner <= window_min[1:-1])
    candidates = np.flatnonzero(strict) + 1
    if len(candidates) == 0:
        return beats
    # max of the envelope over [previous candidate, candidate): reduceat over the segments
    starts = np.concatenate([[0], candidates[:-1]])
    peaks = np.maximum.reduceat(envelope[:candidates[-1] + 1], starts)
    values = envelope[candidates]
    strong = (values <= BEAT_MAX_RATIO * peaks) & (peaks - values >= BEAT_MIN_DROP_M_S)
    beats[candidates[strong]] = True
    return beats


def pool_labels(labels, factor: int = 3):
    """(T, ...) bool at the source rate -> (ceil(T / factor), ...) bool: OR over each group.

    Group i holds source frames [factor i, factor i + factor), matching the decimation that
    keeps source frame factor i as output frame i.
    """
    labels = np.asarray(labels, dtype=bool)
    pad = (-len(labels)) % factor
    padded = np.concatenate([labels, np.zeros((pad,) + labels.shape[1:], dtype=bool)])
    return padded.reshape((-1, factor) + labels.shape[1:]).any(axis=1)


def _mirror_index_and_sign():
    """Mirroring as one gather and one sign flip over the 221 frame channels."""
    index = np.arange(motion.FRAME_DIM)
    sign = np.ones(motion.FRAME_DIM)
    sign[motion.ROOT.start] = -1.0  # root x
    reflect = np.array([-1.0, 1.0, 1.0])
    rotation_sign = (reflect[:, None] * reflect[None, :]).reshape(9)  # M R M flips (x, .) xor (., x)
    for joint, source in enumerate(skeleton.MIRROR_PERMUTATION):
        target = slice(motion.ROTATIONS.start + 9 * joint, motion.ROTATIONS.start + 9 * joint + 9)
        index[target] = motion.ROTATIONS.start + 9 * source + np.arange(9)
        sign[target] = rotation_sign
    index[motion.CONTACTS] = index[motion.CONTACTS][::-1]
    return index, sign


_MIRROR_INDEX, _MIRROR_SIGN = _mirror_index_and_sign()


def mirror_frames(frames):
    """Mirror frame vectors left <-> right (SPEC §1.2). (..., T, 219|221) -> same shape.

    Joint pairs swap, every local rotation becomes M R M with M = diag(-1, 1, 1), root x is
    negated and the two contact channels swap. Applying it twice is the identity.
    """
    frames = np.asarray(frames)
    dim = frames.shape[-1]
    if dim not in (motion.POSE_DIM, motion.FRAME_DIM):
        raise ValueError(f"frame vectors must have {motion.POSE_DIM} or {motion.FRAME_DIM} values, "
                         f"got {frames.shape}")
    return frames[..., _MIRROR_INDEX[:dim]] * _MIRROR_SIGN[:dim].astype(frames.dtype)


def sequence_labels(joints60, fps: float = 60.0, contact_threshold_m_s: float = CONTACT_THRESHOLD_M_S):
    """(T60, 24, 3) source-rate FK joints -> (contacts (T20, 2) bool, beats (T20,) bool) pooled."""
    factor = int(round(fps / motion.FPS))
    contacts = foot_contacts(joints60, fps, contact_threshold_m_s)
    beats = motion_beats(joints60, fps)
    return pool_labels(contacts, factor), pool_labels(beats, factor)
