"""Parametric dance moves keyed on beats, and the SMPL body they drive.

A dance is a sequence of key poses, one per beat. Between two beats every channel (joint
axis-angles, pelvis tilt, root yaw, root travel) moves along an easing curve whose velocity is
zero at both ends, so the body decelerates into every beat and the joint-speed minima (the
motion beats of Ho et al.) fall exactly on the beat times.

Key poses are built per 8-beat phrase from one move of each body part (legs, arms, torso,
root). Leg and torso moves are offsets added to the style's stance; an arm move sets the arms
absolutely (direction of the upper arm + elbow bend), because summing arm directions would not
mean anything. All joint axis-angles are clipped to `JOINT_LIMITS`. `render_dance` stands the
body on the floor (lowest foot joint at floor height) and pins the supporting foot, so weight
shifts move the body and turns pivot on the standing foot.

Conventions (SMPL, y up, facing +z, the dancer's left is +x), checked with FK:
  hip x < 0 swings the leg forward, knee x > 0 bends the knee, left shoulder z < 0 lowers the
  left arm, left elbow y < 0 bends the forearm forward. Right-side joints use the mirrored
  axis-angle (x, -y, -z) of the left-side value (SPEC §1.2 mirror).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rd_jax import skeleton

BEATS_PER_PHRASE = 8

# Left-side joint indices (the right side is MIRROR_PERMUTATION of these).
PELVIS, LHIP, LKNEE, LANKLE, LTOES = 0, 1, 4, 7, 10
SPINE_JOINTS = (3, 6, 9)
NECK, HEAD, LCOLLAR, LSHOULDER, LELBOW, LWRIST = 12, 15, 13, 16, 18, 20
FOOT_JOINTS = (7, 8, 10, 11)
SUPPORT_SOFTNESS_M = 0.01  # height scale of the soft choice of the supporting foot joint
MIRROR_SIGN = np.array([1.0, -1.0, -1.0])


def _limits_table() -> np.ndarray:
    """(24, 2, 3) lower/upper bounds on each joint's axis-angle components, radians."""
    left = {
        PELVIS: ([-0.30, -0.30, -0.25], [0.30, 0.30, 0.25]),  # tilt only; yaw is separate
        LHIP: ([-1.70, -0.60, -0.30], [0.50, 0.60, 0.90]),
        LKNEE: ([0.00, -0.10, -0.10], [2.20, 0.10, 0.10]),
        LANKLE: ([-0.70, -0.30, -0.30], [0.70, 0.30, 0.30]),
        LTOES: ([-0.50, -0.10, -0.10], [0.50, 0.10, 0.10]),
        3: ([-0.50, -0.50, -0.35], [0.50, 0.50, 0.35]),
        6: ([-0.50, -0.50, -0.35], [0.50, 0.50, 0.35]),
        9: ([-0.50, -0.50, -0.35], [0.50, 0.50, 0.35]),
        NECK: ([-0.50, -0.60, -0.40], [0.50, 0.60, 0.40]),
        HEAD: ([-0.40, -0.50, -0.30], [0.40, 0.50, 0.30]),
        LCOLLAR: ([-0.30, -0.40, -0.40], [0.30, 0.40, 0.50]),
        LSHOULDER: ([-1.60, -1.90, -1.70], [1.60, 1.90, 1.70]),
        LELBOW: ([-1.00, -2.40, -0.20], [1.00, 0.05, 0.20]),
        LWRIST: ([-0.80, -0.80, -0.80], [0.80, 0.80, 0.80]),
        22: ([-0.30, -0.30, -0.30], [0.30, 0.30, 0.30]),
    }
    table = np.zeros((skeleton.NUM_JOINTS, 2, 3))
    for joint, (low, high) in left.items():
        table[joint] = low, high
        mirror = skeleton.MIRROR_PERMUTATION[joint]
        if mirror != joint:
            # mirrored bounds: x stays, y and z flip sign (and so swap lower/upper)
            flipped = np.array([low, high]) * MIRROR_SIGN
            table[mirror] = np.minimum(flipped[0], flipped[1]), np.maximum(flipped[0], flipped[1])
    return table


JOINT_LIMITS = _limits_table()


def clip_to_joint_limits(axis_angles: np.ndarray) -> np.ndarray:
    """(..., 24, 3) axis-angles clipped to JOINT_LIMITS (joint 0 = pelvis tilt)."""
    return np.clip(axis_angles, JOINT_LIMITS[:, 0], JOINT_LIMITS[:, 1])


@dataclass
class PhraseKeys:
    """Key values at the beats of one 8-beat phrase.

    poses:  (8, 24, 3) axis-angle at beats 0..7 (joint 0 = pelvis tilt, without yaw).
    yaw:    (9,) root yaw at beats 0..8 relative to the phrase start; yaw[8] is the net turn
            handed on to the next phrase (a multiple of 2 pi keeps repeats identical).
    travel: (9, 2) root (x, z) offset at beats 0..8 relative to the phrase start, metres.
    """

    poses: np.ndarray
    yaw: np.ndarray
    travel: np.ndarray

    @staticmethod
    def zeros() -> "PhraseKeys":
        return PhraseKeys(np.zeros((BEATS_PER_PHRASE, skeleton.NUM_JOINTS, 3)),
                          np.zeros(BEATS_PER_PHRASE + 1), np.zeros((BEATS_PER_PHRASE + 1, 2)))

    def __add__(self, other: "PhraseKeys") -> "PhraseKeys":
        return PhraseKeys(self.poses + other.poses, self.yaw + other.yaw, self.travel + other.travel)


def _add_joint(keys: PhraseKeys, beats, joint: int, axis_angle, side: int = 1) -> None:
    """Add a left-side axis-angle to `joint` (side +1) or to its mirror joint (side -1)."""
    target = joint if side > 0 else skeleton.MIRROR_PERMUTATION[joint]
    value = np.asarray(axis_angle, dtype=float) * (1.0 if side > 0 else MIRROR_SIGN)
    keys.poses[beats, target] += value


def _bend_leg(keys: PhraseKeys, beats, depth: float, side: int) -> None:
    """Knee bend with hip and ankle compensating so the foot stays flat on the floor."""
    _add_joint(keys, beats, LHIP, [-0.5 * depth, 0, 0], side)
    _add_joint(keys, beats, LKNEE, [depth, 0, 0], side)
    _add_joint(keys, beats, LANKLE, [-0.5 * depth, 0, 0], side)


def upper_arm_axis_angle(elevation: float, forward: float) -> np.ndarray:
    """Left shoulder axis-angle pointing the upper arm in a direction, (3,).

    elevation: 0 = hanging down, pi/2 = horizontal, pi = overhead.
    forward: heading of the arm around the vertical, 0 = out to the side, pi/2 = in front.
    The rotation is the shortest one from the rest direction (+x) to the target direction.
    """
    direction = np.array([np.sin(elevation) * np.cos(forward), -np.cos(elevation),
                          np.sin(elevation) * np.sin(forward)])
    rest = np.array([1.0, 0.0, 0.0])
    axis = np.cross(rest, direction)
    sin_angle = np.linalg.norm(axis)
    angle = np.arctan2(sin_angle, rest @ direction)
    return np.zeros(3) if sin_angle < 1e-9 else axis / sin_angle * angle


def _set_arm(keys: PhraseKeys, beat: int, side: int, elevation: float, forward: float,
             elbow: float, wrist: float = 0.0) -> None:
    _add_joint(keys, beat, LSHOULDER, upper_arm_axis_angle(elevation, forward), side)
    _add_joint(keys, beat, LELBOW, [0, -elbow, 0], side)
    _add_joint(keys, beat, LWRIST, [0, 0, wrist], side)


# Every move is `move(amount, rng) -> PhraseKeys`: amount scales its amplitude (about 0.7-1.3),
# rng picks sides and variants. The MOVES table below names them per body part.

# --- leg moves: offsets on the stance -------------------------------------------------------

def legs_bounce(amount, rng):
    """Both knees bend on the even beats, nearly straighten on the odd ones."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        depth = 0.45 * amount if beat % 2 == 0 else 0.08 * amount
        for side in (1, -1):
            _bend_leg(keys, beat, depth, side)
    return keys


def legs_step_touch(amount, rng):
    """Step out to one side and close: the stepping hip abducts, the standing knee bends. The
    weight shift between the feet (support-foot pinning in `render_dance`) moves the body."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        side = first if beat % 4 < 2 else -first
        if beat % 2 == 0:
            _add_joint(keys, beat, LHIP, [0, 0, 0.35 * amount], side)
            _bend_leg(keys, beat, 0.35 * amount, -side)
        else:
            for both in (1, -1):
                _bend_leg(keys, beat, 0.15 * amount, both)
    return keys


def legs_kick(amount, rng):
    """Chamber on beats 2 and 6, kick forward on 3 and 7, alternating legs."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        side = first if beat < 4 else -first
        _bend_leg(keys, beat, 0.2 * amount, -side)
        if beat % 4 == 2:
            _add_joint(keys, beat, LHIP, [-0.9 * amount, 0, 0], side)
            _add_joint(keys, beat, LKNEE, [1.4 * amount, 0, 0], side)
        elif beat % 4 == 3:
            _add_joint(keys, beat, LHIP, [-1.3 * amount, 0, 0], side)
            _add_joint(keys, beat, LKNEE, [0.1, 0, 0], side)
            _add_joint(keys, beat, LANKLE, [0.4, 0, 0], side)
    return keys


def legs_knee_lift(amount, rng):
    """Alternate knee lifts on the odd beats, both feet down on the even beats."""
    keys = PhraseKeys.zeros()
    side = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        if beat % 2 == 1:
            _add_joint(keys, beat, LHIP, [-1.1 * amount, 0, 0], side)
            _add_joint(keys, beat, LKNEE, [1.5 * amount, 0, 0], side)
            _bend_leg(keys, beat, 0.15, -side)
            side = -side
        else:
            for both in (1, -1):
                _bend_leg(keys, beat, 0.3 * amount, both)
    return keys


def legs_heel_twist(amount, rng):
    """Both legs rotate in and out together (a house-style twist), knees soft."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        turn = 0.45 * amount * (1 if beat % 2 == 0 else -1)
        for side in (1, -1):
            _add_joint(keys, beat, LHIP, [0, turn * side, 0], side)
            _bend_leg(keys, beat, 0.25 * amount, side)
    return keys


def legs_lunge(amount, rng):
    """Deep side lunges: one knee bends deep while the other leg reaches out straight."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        side = first if beat % 2 == 0 else -first
        _bend_leg(keys, beat, 0.9 * amount, side)
        _add_joint(keys, beat, LHIP, [0, 0, 0.45 * amount], -side)
        _add_joint(keys, beat, PELVIS, [0, 0, -0.08 * amount * side], 1)
    return keys


def legs_cross_step(amount, rng):
    """Toprock-style cross steps: one leg crosses in front, then steps back out."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        side = first if beat % 4 < 2 else -first
        if beat % 2 == 0:
            _add_joint(keys, beat, LHIP, [-0.45 * amount, 0, -0.25 * amount], side)
            _add_joint(keys, beat, LKNEE, [0.5 * amount, 0, 0], side)
            _bend_leg(keys, beat, 0.3 * amount, -side)
        else:
            _add_joint(keys, beat, LHIP, [0, 0, 0.3 * amount], side)
            for both in (1, -1):
                _bend_leg(keys, beat, 0.35 * amount, both)
    return keys


def legs_plie(amount, rng):
    """Turned-out plie on the even beats, rise on the odd ones."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        for side in (1, -1):
            _add_joint(keys, beat, LHIP, [0, -0.4 * amount, 0.25 * amount], side)
            if beat % 2 == 0:
                _bend_leg(keys, beat, 0.7 * amount, side)
            else:
                _add_joint(keys, beat, LANKLE, [0.35 * amount, 0, 0], side)
    return keys


def legs_stomp(amount, rng):
    """Wide stance; a foot lifts high on the odd beats and stomps down on the even ones."""
    keys = PhraseKeys.zeros()
    side = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        for both in (1, -1):
            _add_joint(keys, beat, LHIP, [0, 0, 0.3 * amount], both)
            _bend_leg(keys, beat, 0.6 * amount, both)
        if beat % 2 == 1:
            _add_joint(keys, beat, LHIP, [-0.7 * amount, 0, 0], side)
            _add_joint(keys, beat, LKNEE, [0.9 * amount, 0, 0], side)
            side = -side
    return keys


# --- arm moves: absolute arm poses -----------------------------------------------------------

def arms_swing(amount, rng):
    """Arms swing forward and back in opposition."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        sign = 1 if beat % 2 == 0 else -1
        for side in (1, -1):
            _set_arm(keys, beat, side, 0.45 + 0.5 * amount * (sign * side > 0), 1.1 * sign * side, 0.5)
    return keys


def arms_pump(amount, rng):
    """Elbows bent at 90 degrees, fists pumping up on the odd beats."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        up = beat % 2 == 1
        for side in (1, -1):
            _set_arm(keys, beat, side, 0.5 + (0.7 * amount if up else 0.0), 1.2, 1.6 - (0.5 if up else 0.0))
    return keys


def arms_wave(amount, rng):
    """A wave travels from one arm across to the other: elevation rises joint by joint."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        phase = 2 * np.pi * beat / 4
        for side in (1, -1):
            lag = 0.0 if side == first else np.pi / 2
            _set_arm(keys, beat, side, np.pi / 2 + 0.35 * amount * np.sin(phase - lag), 0.2,
                     0.6 + 0.6 * np.sin(phase - lag - np.pi / 3), 0.5 * np.sin(phase - lag - 2 * np.pi / 3))
    return keys


def arms_punch(amount, rng):
    """One arm punches straight forward while the other chambers at the hip, alternating."""
    keys = PhraseKeys.zeros()
    side = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        _set_arm(keys, beat, side, np.pi / 2 * min(amount, 1.0), 1.45, 0.05)
        _set_arm(keys, beat, -side, 0.45, 0.9, 2.0)
        side = -side
    return keys


def arms_hits(amount, rng):
    """Sharp arm positions (a popping vocabulary), a new one on every beat."""
    keys = PhraseKeys.zeros()
    # ordered so that neighbours are similar: each hit moves at most two shapes along, which
    # keeps the hands below ~9 m/s even with sharp easing
    shapes = [(0.4, 1.0, 2.0), (0.6, 0.5, 1.57), (np.pi / 2, 0.6, 0.8), (np.pi / 2, 0.0, 1.57),
              (np.pi / 2, 1.2, 0.2), (2.0, 0.4, 1.2)]
    for side in (1, -1):
        shape = int(rng.integers(len(shapes)))
        for beat in range(BEATS_PER_PHRASE):
            shape = int(np.clip(shape + rng.choice([-2, -1, 1, 2]), 0, len(shapes) - 1))
            elevation, forward, elbow = shapes[shape]
            _set_arm(keys, beat, side, elevation * min(amount, 1.2), forward, elbow)
    return keys


def arms_reach(amount, rng):
    """Alternate overhead reaches, the other arm opens to the side (jazz line)."""
    keys = PhraseKeys.zeros()
    side = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        _set_arm(keys, beat, side, 2.5 * min(amount, 1.1), 0.5, 0.2)
        _set_arm(keys, beat, -side, 1.3, 0.2, 0.3)
        if beat % 2 == 1:
            side = -side
    return keys


def arms_whip(amount, rng):
    """Waacking: forearms whip overhead and back down, elbows snapping."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        for side in (1, -1):
            overhead = (beat + (side < 0)) % 2 == 0
            if overhead:
                _set_arm(keys, beat, side, 2.6 * min(amount, 1.1), 0.3, 1.9, 0.6)
            else:
                _set_arm(keys, beat, side, 1.1, 0.9, 0.3, -0.6)
    return keys


def arms_point(amount, rng):
    """Locking points: both arms point forward, then the wrists roll and lock by the head."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        for side in (1, -1):
            if beat % 4 in (0, 1):
                _set_arm(keys, beat, side, 1.5 * min(amount, 1.05), 1.3 if beat % 4 == 0 else 0.3, 0.1)
            else:
                _set_arm(keys, beat, side, 1.9, 0.5, 2.1 if beat % 4 == 2 else 1.4, 0.7)
    return keys


# --- torso moves: offsets on spine, neck and pelvis -------------------------------------------

def torso_twist(amount, rng):
    """Upper body twists left and right on alternate beats."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        turn = 0.15 * amount * (1 if beat % 2 == 0 else -1)
        for joint in SPINE_JOINTS:
            _add_joint(keys, beat, joint, [0, turn, 0])
    return keys


def torso_chest_pop(amount, rng):
    """Chest pops forward on the even beats, contracts on the odd ones."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        bend = 0.12 * amount * (1 if beat % 2 == 0 else -1)
        for joint in SPINE_JOINTS[1:]:
            _add_joint(keys, beat, joint, [-bend, 0, 0])
        _add_joint(keys, beat, NECK, [bend, 0, 0])
    return keys


def torso_hip_sway(amount, rng):
    """Pelvis rolls side to side, the spine counter-bends to keep the head over the feet."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        roll = 0.12 * amount * (1 if beat % 2 == 0 else -1)
        _add_joint(keys, beat, PELVIS, [0, 0, roll])
        for joint in SPINE_JOINTS:
            _add_joint(keys, beat, joint, [0, 0, -roll / 2])
    return keys


def torso_side_lean(amount, rng):
    """Lean to one side for four beats, then the other, with a head tilt."""
    keys = PhraseKeys.zeros()
    first = rng.choice([1, -1])
    for beat in range(BEATS_PER_PHRASE):
        lean = 0.1 * amount * (first if beat < 4 else -first) * (1.0 if beat % 2 == 0 else 0.5)
        for joint in SPINE_JOINTS:
            _add_joint(keys, beat, joint, [0, 0, lean])
        _add_joint(keys, beat, HEAD, [0, 0, lean])
    return keys


def torso_head_nod(amount, rng):
    """Head nods down on every beat, with a slight forward lean of the chest."""
    keys = PhraseKeys.zeros()
    for beat in range(BEATS_PER_PHRASE):
        nod = 0.3 * amount if beat % 2 == 0 else -0.1 * amount
        _add_joint(keys, beat, NECK, [nod, 0, 0])
        _add_joint(keys, beat, 9, [0.3 * nod, 0, 0])
    return keys


# --- root moves: yaw and travel --------------------------------------------------------------

def root_still(amount, rng):
    return PhraseKeys.zeros()


def root_spin(amount, rng):
    """A full turn over beats 4..8 (net 2 pi, so the next phrase starts facing front), pivoting
    on one foot while the other leg is drawn up."""
    keys = PhraseKeys.zeros()
    direction = rng.choice([1, -1])
    keys.yaw[5:] = direction * 2 * np.pi * np.array([1 / 4, 2 / 4, 3 / 4, 1.0])
    lifted = -direction  # the leg on the outside of the turn comes up
    _add_joint(keys, slice(5, 8), LHIP, [-0.5 * amount, 0, 0], lifted)
    _add_joint(keys, slice(5, 8), LKNEE, [1.0 * amount, 0, 0], lifted)
    return keys


def root_quarter_turns(amount, rng):
    """Turn a quarter to one side on beat 2, back to front on beat 4, the other side on 6."""
    keys = PhraseKeys.zeros()
    direction = rng.choice([1, -1])
    keys.yaw[2:4] = direction * np.pi / 2 * min(amount, 1.0)
    keys.yaw[6:8] = -direction * np.pi / 2 * min(amount, 1.0)
    return keys


def root_travel(amount, rng):
    """Drift forward for four beats and back for four, ending where the phrase began (slowly:
    the feet slide by this much)."""
    keys = PhraseKeys.zeros()
    heading = rng.uniform(0, 2 * np.pi)
    distance = 0.06 * amount * np.array([0, 1, 2, 3, 4, 3, 2, 1, 0])
    keys.travel += distance[:, None] * np.array([np.sin(heading), np.cos(heading)])
    return keys


MOVES = {
    "legs": {"bounce": legs_bounce, "step_touch": legs_step_touch, "kick": legs_kick,
             "knee_lift": legs_knee_lift, "heel_twist": legs_heel_twist, "lunge": legs_lunge,
             "cross_step": legs_cross_step, "plie": legs_plie, "stomp": legs_stomp},
    "arms": {"swing": arms_swing, "pump": arms_pump, "wave": arms_wave, "punch": arms_punch,
             "hits": arms_hits, "reach": arms_reach, "whip": arms_whip, "point": arms_point},
    "torso": {"twist": torso_twist, "chest_pop": torso_chest_pop, "hip_sway": torso_hip_sway,
              "side_lean": torso_side_lean, "head_nod": torso_head_nod},
    "root": {"still": root_still, "spin": root_spin, "quarter_turns": root_quarter_turns,
             "travel": root_travel},
}
BODY_PARTS = tuple(MOVES)


@dataclass(frozen=True)
class Stance:
    """A style's resting posture, the base every leg and torso move is added to."""

    knee_bend: float       # radians of knee bend with flat feet
    width: float           # hip abduction, radians
    chest_lean: float      # forward lean of the spine, radians (negative = upright/back)


def stance_keys(stance: Stance) -> PhraseKeys:
    keys = PhraseKeys.zeros()
    beats = slice(None)
    for side in (1, -1):
        _bend_leg(keys, beats, stance.knee_bend, side)
        _add_joint(keys, beats, LHIP, [0, 0, stance.width], side)
        _add_joint(keys, beats, LANKLE, [0, 0, -stance.width], side)  # keep the soles flat
    for joint in SPINE_JOINTS:
        _add_joint(keys, beats, joint, [stance.chest_lean / 3, 0, 0])
    return keys


def compose_phrase(stance: Stance, moves: dict, amounts: dict, rng: np.random.Generator) -> PhraseKeys:
    """One phrase from a move name per body part: stance + legs + arms + torso + root, clipped.

    moves: {"legs": name, "arms": name, "torso": name, "root": name}; amounts: same keys -> float.
    """
    keys = stance_keys(stance)
    for part in BODY_PARTS:
        keys = keys + MOVES[part][moves[part]](amounts[part], rng)
    keys.poses = clip_to_joint_limits(keys.poses)
    return keys


def ease(progress: np.ndarray, power: float) -> np.ndarray:
    """Easing curve s^p / (s^p + (1-s)^p) on [0, 1]: 0 -> 0, 1 -> 1, zero slope at both ends
    for p > 1; larger p gives sharper hits (fast in the middle, long settle into the beat)."""
    s = np.clip(progress, 0.0, 1.0)
    a, b = s ** power, (1.0 - s) ** power
    return a / (a + b)


def interpolate_keys(key_times: np.ndarray, key_values: np.ndarray, times: np.ndarray,
                     power: float) -> np.ndarray:
    """Eased interpolation between keys; holds the first/last key outside their span.

    key_times (K,) increasing seconds, key_values (K, ...), times (N,) -> (N, ...).
    """
    index = np.clip(np.searchsorted(key_times, times, side="right") - 1, 0, len(key_times) - 2)
    span = key_times[index + 1] - key_times[index]
    weight = ease((times - key_times[index]) / span, power)
    weight = weight.reshape(weight.shape + (1,) * (key_values.ndim - 1))
    return key_values[index] + weight * (key_values[index + 1] - key_values[index])


def yaw_matrix(yaw: np.ndarray) -> np.ndarray:
    """(...,) yaw angles about +y -> (..., 3, 3) rotation matrices."""
    c, s = np.cos(yaw), np.sin(yaw)
    zero, one = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([c, zero, s, zero, one, zero, -s, zero, c], axis=-1).reshape(yaw.shape + (3, 3))


def render_dance(key_times: np.ndarray, key_poses: np.ndarray, key_yaw: np.ndarray,
                 key_travel: np.ndarray, num_frames: int, fps: float, power: float,
                 floor_height: float = 0.0):
    """Sample a beat-keyed dance at `fps` and stand it on the floor.

    Args:
      key_times: (K,) beat times in seconds (may start before 0 and end after the last frame).
      key_poses: (K, 24, 3) axis-angles (joint 0 = pelvis tilt); key_yaw (K,); key_travel (K, 2).
      num_frames: frames to render, frame n at time n / fps.
      power: easing power of the style (see `ease`).
    Returns:
      smpl_poses (num_frames, 72) float32 axis-angle with joint 0 = yaw * tilt, and
      world translation (num_frames, 3) float32 in metres, chosen per frame so that the lowest
      ankle/toe joint touches `floor_height`. Every frame has a supporting foot (no jumps).
    """
    times = np.arange(num_frames) / fps
    poses = interpolate_keys(key_times, key_poses, times, power)
    yaw = interpolate_keys(key_times, key_yaw, times, power)
    travel = interpolate_keys(key_times, key_travel, times, power)
    rotations = skeleton.axis_angle_to_matrix(poses)
    rotations[:, 0] = yaw_matrix(yaw) @ rotations[:, 0]
    joints = skeleton.forward_kinematics(rotations, np.zeros((num_frames, 3)))
    feet = joints[:, FOOT_JOINTS]
    lowest = feet[:, :, 1].min(axis=1)
    height = floor_height - lowest
    # pin the supporting foot: the root moves against the horizontal motion of the foot joints
    # near the floor (softly weighted by height, so a change of support foot is smooth), and
    # turns pivot on the standing foot instead of sliding it; keyed travel comes on top
    weight = np.exp(-(feet[:, :, 1] - lowest[:, None]) / SUPPORT_SOFTNESS_M)
    weight /= weight.sum(axis=1, keepdims=True)
    foot_step = feet[1:, :, [0, 2]] - feet[:-1, :, [0, 2]]
    support_step = np.einsum("tj,tjc->tc", 0.5 * (weight[1:] + weight[:-1]), foot_step)
    pinned = -np.concatenate([np.zeros((1, 2)), np.cumsum(support_step, axis=0)])
    horizontal = travel + pinned
    translation = np.stack([horizontal[:, 0], height, horizontal[:, 1]], axis=-1)
    poses[:, 0] = skeleton.matrix_to_axis_angle(rotations[:, 0])
    return (poses.reshape(num_frames, -1).astype(np.float32), translation.astype(np.float32))
