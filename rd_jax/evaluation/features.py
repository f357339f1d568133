"""Kinetic (72-D) and manual (32-D) motion features of the AIST++ API (SPEC §5), vectorised.

Every published AIST++ FID is computed on these features, so they follow the AIST++ API bug
for bug (its `features/kinetic.py`, `manual.py`, `utils.py`):
- kinetic: dt = 1/60 s per frame whatever the input rate; velocities averaged over a ±2 frame
  window; the "energy expenditure" term keeps the upstream precedence bug (see
  `_energy_acceleration`). The `fixed` variant corrects it and must never be mixed with
  `aistpp` numbers.
- manual: 32 boolean relations per frame (frames 1..T-1, each with its previous frame),
  averaged over frames; velocities use 1/120 s per frame; thresholds scale fixed SMPL-male
  lengths.
Inputs are FK joints (T, 24, 3), y up, SMPL metres; computed in float64, returned as float32.
"""
from __future__ import annotations

import numpy as np

from rd_jax import skeleton

KINETIC_DIM = 72
MANUAL_DIM = 32
KINETIC_VARIANTS = ("aistpp", "fixed")

KINETIC_FRAME_TIME = 1.0 / 60.0
KINETIC_WINDOW = 2
MANUAL_FRAME_TIME = 1.0 / 120.0

# SMPL-male rest joints the AIST++ API measures its reference lengths between.
_REST_LSHOULDER = np.array([1.99113488e-01, 2.36807942e-01, -1.80702247e-02])
_REST_LELBOW = np.array([4.54445392e-01, 2.21158922e-01, -4.10167128e-02])
_REST_RSHOULDER = np.array([-1.91692337e-01, 2.36928746e-01, -1.23055102e-02])
_REST_LHIP = np.array([5.64076714e-02, -3.23069185e-01, 1.09197125e-02])
_REST_RHIP = np.array([-6.24834076e-02, -3.31302464e-01, 1.50412619e-02])
HUMERUS_LENGTH = float(np.linalg.norm(_REST_LSHOULDER - _REST_LELBOW))  # hl = 0.2568381
SHOULDER_WIDTH = float(np.linalg.norm(_REST_LSHOULDER - _REST_RSHOULDER))  # sw = 0.3908484
HIP_WIDTH = float(np.linalg.norm(_REST_LHIP - _REST_RHIP))  # hw = 0.1192471

_JOINT = {name: index for index, name in enumerate(skeleton.SMPL_JOINT_NAMES)}
_HL, _SW, _HW = HUMERUS_LENGTH, SHOULDER_WIDTH, HIP_WIDTH

# The 32 relations of the AIST++ `manual.py`, in its order: (kind, points, threshold).
# Points are joint names or the virtual points zero, y_unit, minus_y_unit and y_min
# (0, lowest joint height of the frame, 0).
MANUAL_RELATIONS = (
    ("nmove", ("neck", "rhip", "lhip", "rwrist"), 1.8 * _HL),
    ("nmove", ("neck", "lhip", "rhip", "lwrist"), 1.8 * _HL),
    ("nplane", ("chest", "neck", "neck", "rwrist"), 0.2 * _HL),
    ("nplane", ("chest", "neck", "neck", "lwrist"), 0.2 * _HL),
    ("move", ("belly", "chest", "chest", "rwrist"), 1.8 * _HL),
    ("move", ("belly", "chest", "chest", "lwrist"), 1.8 * _HL),
    ("angle", ("relbow", "rshoulder", "relbow", "rwrist"), (0, 110)),
    ("angle", ("lelbow", "lshoulder", "lelbow", "lwrist"), (0, 110)),
    ("nplane", ("lshoulder", "rshoulder", "lwrist", "rwrist"), 2.5 * _SW),
    ("move", ("lwrist", "rwrist", "rwrist", "lwrist"), 1.4 * _HL),
    ("move", ("rwrist", "root", "lwrist", "root"), 1.4 * _HL),
    ("move", ("lwrist", "root", "rwrist", "root"), 1.4 * _HL),
    ("fast", ("rwrist",), 2.5 * _HL),
    ("fast", ("lwrist",), 2.5 * _HL),
    ("plane", ("root", "lhip", "ltoes", "rankle"), 0.38 * _HL),
    ("plane", ("root", "rhip", "rtoes", "lankle"), 0.38 * _HL),
    ("nplane", ("zero", "y_unit", "y_min", "rankle"), 1.2 * _HL),
    ("nplane", ("zero", "y_unit", "y_min", "lankle"), 1.2 * _HL),
    ("nplane", ("lhip", "rhip", "lankle", "rankle"), 2.1 * _HW),
    ("angle", ("rknee", "rhip", "rknee", "rankle"), (0, 110)),
    ("angle", ("lknee", "lhip", "lknee", "lankle"), (0, 110)),
    ("fast", ("rankle",), 2.5 * _HL),
    ("fast", ("lankle",), 2.5 * _HL),
    ("angle", ("neck", "root", "rshoulder", "relbow"), (25, 180)),
    ("angle", ("neck", "root", "lshoulder", "lelbow"), (25, 180)),
    ("angle", ("neck", "root", "rhip", "rknee"), (50, 180)),
    ("angle", ("neck", "root", "lhip", "lknee"), (50, 180)),
    ("plane", ("rankle", "neck", "lankle", "root"), 0.5 * _HL),
    ("angle", ("neck", "root", "zero", "y_unit"), (70, 110)),
    ("nplane", ("zero", "minus_y_unit", "y_min", "rwrist"), -1.2 * _HL),
    ("nplane", ("zero", "minus_y_unit", "y_min", "lwrist"), -1.2 * _HL),
    ("fast", ("root",), 2.3 * _HL),
)
assert len(MANUAL_RELATIONS) == MANUAL_DIM


def check_joints(joints, name="joints") -> np.ndarray:
    """Validate a (T, 24, 3) joint sequence with T >= 3 and finite values; returns float64."""
    joints = np.asarray(joints)
    if joints.ndim != 3 or joints.shape[1:] != (skeleton.NUM_JOINTS, 3):
        raise ValueError(f"{name}: expected joints of shape (T, 24, 3), got {joints.shape}")
    if joints.shape[0] < 3:
        raise ValueError(f"{name}: motion features need at least 3 frames, got {joints.shape[0]}")
    if not np.all(np.isfinite(joints)):
        raise ValueError(f"{name}: joints contain NaN or infinite values")
    return joints.astype(np.float64)


def _window_sum(values, half_width):
    """Sum over a centred window of +-half_width rows, zero beyond the ends. (K, ...) -> (K, ...)."""
    padded = np.concatenate([np.zeros((half_width,) + values.shape[1:]), values,
                             np.zeros((half_width,) + values.shape[1:])])
    return sum(padded[shift:shift + len(values)] for shift in range(2 * half_width + 1))


def _windowed_velocity(positions, frame_time):
    """Velocity at frames i = 1..T-1 averaged over the steps p[k]-p[k-1], k in [i-2, i+2] ∩ [1, T-1].

    (T, J, 3) -> (T-1, J, 3). The sum of consecutive steps telescopes to p[hi] - p[lo-1].
    """
    count = len(positions)
    frame = np.arange(1, count)
    lo = np.maximum(frame - KINETIC_WINDOW, 1)
    hi = np.minimum(frame + KINETIC_WINDOW, count - 1)
    steps = (hi - lo + 1).astype(np.float64)
    return (positions[hi] - positions[lo - 1]) / (steps * frame_time)[:, None, None]


def _energy_acceleration(positions, frame_time, variant):
    """Per-frame "acceleration" at frames k = 1..T-2. (T, J, 3) -> (T-2, J, 3).

    Upstream computes v1 = p[k] - p[k-1] / dt (division binds first), so the term grows with
    the absolute position; `fixed` uses (p[k] - p[k-1]) / dt.
    """
    next_velocity = (positions[2:] - positions[1:-1]) / frame_time
    if variant == "aistpp":
        prev_velocity = positions[1:-1] - positions[:-2] / frame_time
    else:
        prev_velocity = (positions[1:-1] - positions[:-2]) / frame_time
    return (next_velocity - prev_velocity) / frame_time


def _windowed_energy(positions, frame_time, variant):
    """|mean acceleration| at frames i = 1..T-1 over k in [i-2, i+2] ∩ [1, T-2]. -> (T-1, J)."""
    acceleration = _energy_acceleration(positions, frame_time, variant)  # row r is frame k = r + 1
    # frame i's window k = i-2..i+2 is rows i-3..i+1, centred on row i-1; one empty row
    # appended gives one output per frame 1..T-1
    sums = _window_sum(np.concatenate([acceleration, np.zeros((1,) + acceleration.shape[1:])]),
                       KINETIC_WINDOW)
    counts = _window_sum(np.concatenate([np.ones(len(acceleration)), [0.0]]), KINETIC_WINDOW)
    return np.linalg.norm(sums / counts[:, None, None], axis=-1)


def kinetic_features(joints, variant="aistpp") -> np.ndarray:
    """AIST++ kinetic features. (T, 24, 3) joints -> (72,) float32.

    Per joint, in joint order: mean horizontal kinetic energy |v_xz|^2, mean vertical kinetic
    energy v_y^2 and mean "energy expenditure" |a|, means over frames 1..T-1.
    """
    if variant not in KINETIC_VARIANTS:
        raise ValueError(f"unknown kinetic variant {variant!r}; choose one of {KINETIC_VARIANTS}")
    positions = check_joints(joints)
    velocity = _windowed_velocity(positions, KINETIC_FRAME_TIME)
    horizontal = np.mean(velocity[..., 0] ** 2 + velocity[..., 2] ** 2, axis=0)
    vertical = np.mean(velocity[..., 1] ** 2, axis=0)
    energy = np.mean(_windowed_energy(positions, KINETIC_FRAME_TIME, variant), axis=0)
    return np.stack([horizontal, vertical, energy], axis=-1).reshape(-1).astype(np.float32)


def _point(name, frames):
    """Joint or virtual point of every frame. frames (F, 24, 3) -> (F, 3) (or broadcastable (3,))."""
    if name == "zero":
        return np.zeros(3)
    if name == "y_unit":
        return np.array([0.0, 1.0, 0.0])
    if name == "minus_y_unit":
        return np.array([0.0, -1.0, 0.0])
    if name == "y_min":
        lowest = np.min(frames[..., 1], axis=-1)
        return np.stack([np.zeros_like(lowest), lowest, np.zeros_like(lowest)], axis=-1)
    return frames[:, _JOINT[name]]


# written out per coordinate: numpy reductions over a length-3 last axis are several times slower
def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _norm(a):
    return np.sqrt(_dot(a, a))


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _relation(kind, names, threshold, current, previous):
    """One manual relation for every frame pair. current/previous (F, 24, 3) -> (F,) bool."""
    points = [_point(name, current) for name in names]
    if kind == "fast":
        speed = _norm(points[0] - _point(names[0], previous)) / MANUAL_FRAME_TIME
        return speed > threshold
    if kind in ("move", "nmove"):
        # velocity of the last-but-one (move) or last (nmove) point relative to point 1
        moving = names[2] if kind == "move" else names[3]
        velocity = (points[names.index(moving)] - points[0]) - (
            _point(moving, previous) - _point(names[0], previous))
        if kind == "move":
            direction = points[1] - points[0]
        else:
            direction = _cross(points[2] - points[0], points[1] - points[0])
        return _dot(velocity, direction) / _norm(direction) / MANUAL_FRAME_TIME > threshold
    if kind == "plane":
        a, b, c, p = points
        normal = _cross(c - a, b - a)
        return _dot(normal, p - a) / _norm(normal) > threshold
    if kind == "nplane":
        n1, n2, a, p = points
        normal = n2 - n1
        return _dot(normal, p - a) / _norm(normal) > threshold
    if kind == "angle":
        j = points[1] - points[0]
        k = points[3] - points[2]
        angle = np.degrees(np.arccos(_dot(j, k) / (_norm(j) * _norm(k))))
        return (angle > threshold[0]) & (angle < threshold[1])
    raise ValueError(f"unknown manual relation {kind!r}")


def manual_frame_features(joints) -> np.ndarray:
    """The 32 boolean relations of frames 1..T-1. (T, 24, 3) -> (T-1, 32) bool."""
    positions = check_joints(joints)
    current, previous = positions[1:], positions[:-1]
    # degenerate geometry (zero-length directions) gives NaN, which compares False upstream too
    with np.errstate(invalid="ignore", divide="ignore"):
        columns = [_relation(kind, names, threshold, current, previous)
                   for kind, names, threshold in MANUAL_RELATIONS]
    return np.stack(columns, axis=-1)


def manual_features(joints) -> np.ndarray:
    """AIST++ manual (geometric) features: frame-averaged relations. (T, 24, 3) -> (32,) float32."""
    return manual_frame_features(joints).astype(np.float32).mean(axis=0)


def motion_features(joints, kinetic_variant="aistpp") -> dict:
    """Both feature sets of one sequence: {"kinetic": (72,), "manual": (32,)} float32."""
    return {"kinetic": kinetic_features(joints, kinetic_variant), "manual": manual_features(joints)}
