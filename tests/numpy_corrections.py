"""Plain numpy (float64) references of the rollout's corrections (rd_jax.generation.corrections),
written from their definitions frame by frame and foot by foot, with nothing of rd_jax but the
skeleton's constants: forward kinematics and the rotation exponential are our own here, the
logarithm scipy's.

Frames are (221,) vectors (SPEC §1.2): root x, y, z; 24 row-major 3x3 rotations; 2 contacts.
"""
import numpy as np
from scipy.spatial.transform import Rotation

from rd_jax.skeleton import SMPL_J0, SMPL_OFFSETS, SMPL_PARENTS

ANKLES, TOES, PELVIS, NECK = (7, 8), (10, 11), 0, 12
FLOOR_CONTACT_M, CONTACT_THRESHOLD = 0.03, 0.5


def rotations_of(frame):
    return np.asarray(frame, np.float64)[3:219].reshape(24, 3, 3)


def joints_of(frame):
    """(221,) frame -> (24, 3) joint positions: p_0 = root + J0, p_j = p_parent + G_parent offset_j."""
    frame = np.asarray(frame, np.float64)
    local = rotations_of(frame)
    positions, world = [frame[:3] + SMPL_J0], [local[0]]
    for joint in range(1, 24):
        parent = SMPL_PARENTS[joint]
        positions.append(positions[parent] + world[parent] @ SMPL_OFFSETS[joint])
        world.append(world[parent] @ local[joint])
    return np.stack(positions)


def exp_map(axis_angle):
    """(3,) axis * angle -> 3x3 rotation (Rodrigues)."""
    angle = np.linalg.norm(axis_angle)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = axis_angle / angle
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def log_map(rotation):
    """3x3 rotation -> (3,) axis * angle (scipy's, well conditioned up to pi)."""
    return Rotation.from_matrix(rotation).as_rotvec()


def joint_limits(motion_mean, motion_std, sigmas, floor_rad=0.25):
    """(221,) moments -> (24, 3, 3) nearest rotations to the mean blocks (polar factor), (24,)
    max angles sigmas * sqrt(sum of a block's variances / 2), at least floor_rad, at most pi,
    pi for the global orientation."""
    means, limits = [], []
    for joint in range(24):
        u, _, vt = np.linalg.svd(np.asarray(motion_mean, np.float64)[3 + 9 * joint:12 + 9 * joint].reshape(3, 3))
        means.append(u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt)
        spread = np.sqrt(np.sum(np.asarray(motion_std, np.float64)[3 + 9 * joint:12 + 9 * joint] ** 2) / 2)
        limits.append(np.pi if joint == 0 else min(max(sigmas * spread, floor_rad), np.pi))
    return np.stack(means), np.array(limits)


def limit_joints(frame, means, max_angles):
    """Each joint's rotation away from its mean shortened to its max angle, along its own axis."""
    out = np.array(frame, np.float64)
    rotations = rotations_of(frame)
    for joint in range(24):
        away = log_map(means[joint].T @ rotations[joint])
        angle = np.linalg.norm(away)
        if angle > max_angles[joint]:
            away = away * max_angles[joint] / angle
        out[3 + 9 * joint:12 + 9 * joint] = (means[joint] @ exp_map(away)).ravel()
    return out


def tilt_deg(frame):
    """Angle of the pelvis-to-neck line from vertical (y up), in degrees."""
    joints = joints_of(frame)
    torso = joints[NECK] - joints[PELVIS]
    return np.degrees(np.arccos(torso[1] / np.linalg.norm(torso)))


def stand_upright(frame, max_tilt_deg):
    """The global orientation turned about torso x up by the lean beyond max_tilt_deg."""
    out = np.array(frame, np.float64)
    joints = joints_of(frame)
    torso = joints[NECK] - joints[PELVIS]
    excess = np.radians(tilt_deg(frame) - max_tilt_deg)
    if excess > 0:
        axis = np.cross(torso, [0.0, 1.0, 0.0])
        out[3:12] = (exp_map(axis / np.linalg.norm(axis) * excess) @ rotations_of(frame)[0]).ravel()
    return out


def on_floor(joints, foot):
    """Foot `foot` (0 left, 1 right): its toes within 3 cm of the frame's lowest joint."""
    return joints[TOES[foot], 1] - joints[:, 1].min() < FLOOR_CONTACT_M


def plant(frame, previous, predicted, floor_feet):
    """The root moved horizontally by minus the mean step of the feet planted in both frames
    (predicted contact > 0.5 with `predicted`, toes on the floor with `floor_feet`); the toes are
    the foot's point with `floor_feet`, else the ankles."""
    out = np.array(frame, np.float64)
    before, after = joints_of(previous), joints_of(frame)
    steps = []
    for foot in (0, 1):
        planted = True
        for f, joints in ((previous, before), (frame, after)):
            contact = predicted and f[219 + foot] > CONTACT_THRESHOLD
            planted = planted and (contact or (floor_feet and on_floor(joints, foot)))
        if planted:
            point = TOES[foot] if floor_feet else ANKLES[foot]
            steps.append(after[point] - before[point])
    if steps:
        out[[0, 2]] -= np.mean(steps, axis=0)[[0, 2]]
    return out


def put_on_floor(frame, floor):
    """The root moved vertically so the lowest joint is at height `floor`."""
    out = np.array(frame, np.float64)
    out[1] += floor - joints_of(frame)[:, 1].min()
    return out


def constrain(new_frames, previous, floor, *, ground=False, plant_feet=False, plant_floor_feet=False,
              upright_deg=0.0, limits=None):
    """(S, 221) new frames after (221,) previous -> each corrected in turn: joint limits, upright,
    planted feet against the corrected previous frame, floor."""
    corrected = []
    for frame in np.asarray(new_frames, np.float64):
        if limits is not None:
            frame = limit_joints(frame, *limits)
        if upright_deg > 0:
            frame = stand_upright(frame, upright_deg)
        if plant_feet or plant_floor_feet:
            frame = plant(frame, previous, plant_feet, plant_floor_feet)
        if ground:
            frame = put_on_floor(frame, floor)
        corrected.append(frame)
        previous = frame
    return np.stack(corrected)


def random_frames(rng, count, spread=0.25, lean_deg=0.0, slide=0.0, base=None):
    """(count, 221) float32 frames: joint rotations exp(N(0, spread^2)), the global orientation
    leaning up to `lean_deg` (a random heading), the root near 0.9 m (or `base`'s pose moved by
    `slide` m with its rotations nudged), contacts 0.1 or 0.9."""
    frames = np.zeros((count, 221))
    for i in range(count):
        if base is None:
            rotations = [exp_map(rng.normal(0, spread, 3)) for _ in range(24)]
            heading = exp_map(np.array([0.0, rng.uniform(-np.pi, np.pi), 0.0]))
            axis = np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), 0.0, np.sin(a)])
            rotations[0] = exp_map(axis * np.radians(rng.uniform(0, lean_deg))) @ heading
            root = np.array([rng.normal(0, 0.5), 0.9 + rng.normal(0, 0.1), rng.normal(0, 0.5)])
        else:
            rotations = [r @ exp_map(rng.normal(0, 0.05, 3)) for r in rotations_of(base[i])]
            root = base[i, :3] + np.array([rng.uniform(-slide, slide), rng.normal(0, 0.05), rng.uniform(-slide, slide)])
        frames[i, :3], frames[i, 3:219] = root, np.stack(rotations).ravel()
        frames[i, 219:] = rng.choice([0.1, 0.9], 2)
    return frames.astype(np.float32)
