"""BVH on the SMPL skeleton: writer and reader.

Conventions of the files written here:
- Lengths in centimetres (OFFSETs and root positions); SMPL metres x 100.
- Joint names and hierarchy of SPEC §1.3 (rd_jax.skeleton.SMPL_JOINT_NAMES / SMPL_PARENTS),
  joints listed depth first. The root OFFSET is zero and the root's position channels hold the
  pelvis position (SMPL translation + rest pelvis J0): readers that add the root OFFSET to its
  position channels and readers that take the channels as the root's position (bvhio)
  place the pelvis alike.
- Root: 6 channels `Xposition Yposition Zposition Zrotation Yrotation Xrotation`; every other
  joint: `Zrotation Yrotation Xrotation`. Angles in degrees; the local rotation is
  R = Rz(z) @ Ry(y) @ Rx(x) (column vectors), the usual BVH reading of the channel order.
- End Sites on the leaves (head, toes, hands) only mark the bone tips for viewers.
- Frame Time = 1 / fps.

The reader accepts any such file on the SMPL skeleton: metres or centimetres (inferred from the
OFFSETs), any order of the three rotation channels per joint, joints in any depth-first order.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from rd_jax import motion, skeleton
from rd_jax.data.files import atomic_open
from rd_jax.errors import plural
from rd_jax.export.files import ExportError, check_frames

CENTIMETRES_PER_METRE = 100.0
ROTATION_CHANNELS = ("Zrotation", "Yrotation", "Xrotation")
POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")

# Tips drawn beyond the leaf joints, metres in the leaf's frame (SMPL faces +z, y up, left = +x).
END_SITE_OFFSETS = {
    "head": (0.0, 0.10, 0.0),
    "ltoes": (0.0, 0.0, 0.05),
    "rtoes": (0.0, 0.0, 0.05),
    "lhand": (0.08, 0.0, 0.0),
    "rhand": (-0.08, 0.0, 0.0),
}

# Below this cos(pitch) the ZYX decomposition is at gimbal lock: only z - x (or z + x) is
# determined, and x is set to 0.
_GIMBAL_EPS = 1e-6


def _children(joint: int) -> list[int]:
    return [j for j, parent in enumerate(skeleton.SMPL_PARENTS) if parent == joint]


def depth_first_joints() -> list[int]:
    """SMPL joint indices in the order the hierarchy (and each frame's channels) lists them."""
    order, stack = [], [0]
    while stack:
        joint = stack.pop()
        order.append(joint)
        stack.extend(reversed(_children(joint)))
    return order


def _axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """(...,) radians -> (..., 3, 3) rotation about the x, y or z axis."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(angle), np.zeros_like(angle)
    rows = {
        "X": [[one, zero, zero], [zero, c, -s], [zero, s, c]],
        "Y": [[c, zero, s], [zero, one, zero], [-s, zero, c]],
        "Z": [[c, -s, zero], [s, c, zero], [zero, zero, one]],
    }[axis]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_to_matrix(angles: np.ndarray, axes: str = "ZYX") -> np.ndarray:
    """(..., 3) radians about `axes` (in channel order) -> (..., 3, 3) = R_a0 @ R_a1 @ R_a2."""
    angles = np.asarray(angles, dtype=np.float64)
    result = _axis_rotation(axes[0], angles[..., 0])
    for index in (1, 2):
        result = result @ _axis_rotation(axes[index], angles[..., index])
    return result


def matrix_to_euler_zyx(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations -> (..., 3) radians (z, y, x) with R = Rz(z) Ry(y) Rx(x).

    y is in [-pi/2, pi/2]; it comes from atan2(-R20, cos y) rather than asin(-R20), which stays
    accurate near +-90 degrees. At gimbal lock (cos y ~ 0) x is fixed to 0 and z absorbs the
    remaining rotation about the shared axis, so the angles still reproduce R.
    """
    m = np.asarray(matrix, dtype=np.float64)
    cos_y = np.hypot(m[..., 0, 0], m[..., 1, 0])
    locked = cos_y < _GIMBAL_EPS
    y = np.arctan2(-m[..., 2, 0], cos_y)
    z = np.where(locked, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0]))
    x = np.where(locked, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    return np.stack([z, y, x], axis=-1)


def _bvh_text(frames: np.ndarray, fps: float) -> str:
    """Validated (T, 219|221) frames -> the text of a BVH file (contacts are not part of BVH)."""
    frames = motion.rigid_frames(frames)
    root, rotations, _ = motion.unpack_frames(frames)
    order = depth_first_joints()
    lines = ["HIERARCHY"]  # BVH has no comment syntax: strict readers need ROOT right after it

    def emit(joint: int, depth: int) -> None:
        pad = "  " * depth
        name = skeleton.SMPL_JOINT_NAMES[joint]
        offset = np.zeros(3) if joint == 0 else skeleton.SMPL_OFFSETS[joint]
        channels = (POSITION_CHANNELS if joint == 0 else ()) + ROTATION_CHANNELS
        lines.append(f"{pad}{'ROOT' if joint == 0 else 'JOINT'} {name}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET " + " ".join(f"{v * CENTIMETRES_PER_METRE:.6f}" for v in offset))
        lines.append(f"{pad}  CHANNELS {len(channels)} " + " ".join(channels))
        for child in _children(joint):
            emit(child, depth + 1)
        if name in END_SITE_OFFSETS:
            tip = " ".join(f"{v * CENTIMETRES_PER_METRE:.6f}" for v in END_SITE_OFFSETS[name])
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {tip}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    # unwrapping over time keeps spinning joints continuous (179 -> 181, not -179) for viewers
    # that interpolate channels; a multiple of 360 degrees on z or x leaves the rotation unchanged
    euler_degrees = np.degrees(np.unwrap(matrix_to_euler_zyx(rotations[:, order]), axis=0))  # (T, 24, 3)
    pelvis = root + skeleton.SMPL_J0
    values = np.concatenate([pelvis * CENTIMETRES_PER_METRE, euler_degrees.reshape(len(frames), -1)], axis=1)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return "\n".join(lines) + "\n"


def write_bvh(path, frames, fps: float = motion.FPS) -> Path:
    """Write (T, 219|221) frames at `fps` as a BVH file (conventions in the module docstring)."""
    if not fps > 0:
        raise ExportError(f"{path}: fps must be positive, got {fps}")
    text = _bvh_text(check_frames(frames, name=str(path)), fps)
    with atomic_open(path, "w") as handle:
        handle.write(text)
    return Path(path)


def _integer(token: str, what: str, path) -> int:
    try:
        return int(token)
    except ValueError:
        raise ExportError(f"{path}: {what} must be an integer, got {token!r}") from None


class _Joint:
    def __init__(self, name, parent):
        self.name, self.parent = name, parent
        self.offset, self.channels = None, []


def _parse_hierarchy(tokens, path):
    """Token list -> (joints in file order, index of the first token after MOTION).

    `open_blocks` holds the joint of each open `{ }` block (None for an End Site), so OFFSET
    and CHANNELS belong to the innermost block and a JOINT's parent is the enclosing joint.
    """
    joints, open_blocks, position = [], [], 1
    declared = None  # the joint (or None for End Site) whose "{" comes next
    while position < len(tokens):
        token = tokens[position]
        inner = open_blocks[-1] if open_blocks else None
        if token in ("ROOT", "JOINT"):
            if position + 1 >= len(tokens):
                raise ExportError(f"{path}: {token} without a name")
            if (token == "ROOT") != (not open_blocks) or (token == "ROOT" and joints):
                raise ExportError(f"{path}: exactly one ROOT, enclosing every JOINT, is supported")
            declared = _Joint(tokens[position + 1], inner)
            joints.append(declared)
            position += 2
        elif token == "End":
            declared = None  # End Site: only an OFFSET marking a bone tip, ignored
            position += 2
        elif token == "{":
            open_blocks.append(declared)
            position += 1
        elif token == "}":
            if not open_blocks:
                raise ExportError(f"{path}: unbalanced '}}' in HIERARCHY")
            open_blocks.pop()
            position += 1
        elif token == "OFFSET":
            values = tokens[position + 1:position + 4]
            try:
                offset = np.array([float(v) for v in values])
            except ValueError:
                raise ExportError(f"{path}: malformed OFFSET {' '.join(values)}") from None
            if inner is not None:
                inner.offset = offset
            position += 4
        elif token == "CHANNELS":
            if inner is None:
                raise ExportError(f"{path}: CHANNELS outside a joint")
            count = _integer(tokens[position + 1] if position + 1 < len(tokens) else "", "CHANNELS count", path)
            inner.channels = tokens[position + 2:position + 2 + count]
            position += 2 + count
        elif token == "MOTION":
            if open_blocks:
                raise ExportError(f"{path}: unbalanced '{{' in HIERARCHY")
            return joints, position + 1
        else:
            raise ExportError(f"{path}: unexpected token {token!r} in HIERARCHY")
    raise ExportError(f"{path}: no MOTION section")


def _check_smpl_skeleton(joints, path):
    names = [joint.name for joint in joints]
    expected = set(skeleton.SMPL_JOINT_NAMES)
    if set(names) != expected or len(names) != len(expected):
        missing = sorted(expected - set(names))
        extra = sorted(set(names) - expected)
        raise ExportError(f"{path}: not the SMPL skeleton (missing joints {missing}, unexpected {extra})")
    for joint in joints:
        index = skeleton.SMPL_JOINT_NAMES.index(joint.name)
        parent = skeleton.SMPL_PARENTS[index]
        expected_parent = None if parent < 0 else skeleton.SMPL_JOINT_NAMES[parent]
        actual_parent = None if joint.parent is None else joint.parent.name
        if actual_parent != expected_parent:
            raise ExportError(f"{path}: joint {joint.name} has parent {actual_parent}, "
                             f"the SMPL skeleton has {expected_parent}")
        if joint.offset is None:
            raise ExportError(f"{path}: joint {joint.name} has no OFFSET")
        rotation = [c for c in joint.channels if c.endswith("rotation")]
        position = [c for c in joint.channels if c.endswith("position")]
        if sorted(rotation) != sorted(ROTATION_CHANNELS) or len(rotation) + len(position) != len(joint.channels):
            raise ExportError(f"{path}: joint {joint.name} needs the three rotation channels, has {joint.channels}")
        if position and (index != 0 or sorted(position) != sorted(POSITION_CHANNELS)):
            raise ExportError(f"{path}: only the root may have position channels (all three); "
                             f"joint {joint.name} has {position}")


def _metres_per_unit(joints, path) -> float:
    """1.0 for a file in metres, 0.01 in centimetres, judged by the bone lengths."""
    by_name = {joint.name: joint for joint in joints}
    smpl = np.linalg.norm(skeleton.SMPL_OFFSETS[1:], axis=-1)
    found = np.array([np.linalg.norm(by_name[n].offset) for n in skeleton.SMPL_JOINT_NAMES[1:]])
    ratio = float(np.median(found / smpl))
    for unit in (1.0, 1.0 / CENTIMETRES_PER_METRE):
        if abs(ratio * unit - 1.0) < 0.1:
            return unit
    raise ExportError(f"{path}: bone lengths are {ratio:.3g} x those of SMPL in metres; "
                     "expected metres or centimetres")


def read_bvh(path) -> tuple[np.ndarray, float]:
    """Read a BVH on the SMPL skeleton as seed motion.

    Returns:
      frames: (T, 219) float32 frame vectors (root translation in metres, rotation matrices).
      fps: 1 / Frame Time, rounded to an integer when within 1e-3 of one.
    Raises:
      ExportError naming the file when it is missing, malformed or not the SMPL skeleton.
    """
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such BVH file")
    text = path.read_text(errors="replace")
    header, separator, body = text.partition("Frame Time:")
    tokens = [t for line in header.splitlines() if not line.strip().startswith("//") for t in line.split()]
    if not tokens or tokens[0] != "HIERARCHY" or not separator:
        raise ExportError(f"{path}: not a BVH file (needs HIERARCHY ... MOTION ... Frame Time:)")
    joints, after_motion = _parse_hierarchy(tokens, path)
    _check_smpl_skeleton(joints, path)
    if tokens[after_motion:after_motion + 1] != ["Frames:"] or len(tokens) != after_motion + 2:
        raise ExportError(f"{path}: expected 'Frames: <count>' after MOTION")
    num_frames = _integer(tokens[after_motion + 1], "Frames", path)
    body_lines = body.strip().splitlines()
    try:
        frame_time = float(body_lines[0])
        rows = [[float(v) for v in line.split()] for line in body_lines[1:] if line.strip()]
    except (ValueError, IndexError):
        raise ExportError(f"{path}: malformed Frame Time or frame values") from None
    num_channels = sum(len(joint.channels) for joint in joints)
    if num_frames < 1 or len(rows) != num_frames or any(len(row) != num_channels for row in rows):
        widths = sorted({len(row) for row in rows})
        raise ExportError(f"{path}: header says {plural(num_frames, 'frame')} of {plural(num_channels, 'channel')}, "
                          f"found {plural(len(rows), 'frame line')} with {widths} values")
    values = np.array(rows)
    if not np.isfinite(values).all():
        raise ExportError(f"{path}: frame values contain NaN or infinity")
    if not frame_time > 0:
        raise ExportError(f"{path}: Frame Time must be positive, got {frame_time}")

    unit = _metres_per_unit(joints, path)
    rotations = np.zeros((num_frames, skeleton.NUM_JOINTS, 3, 3))
    column = 0
    for joint in joints:
        block = values[:, column:column + len(joint.channels)]
        column += len(joint.channels)
        rotation_columns = [i for i, c in enumerate(joint.channels) if c.endswith("rotation")]
        axes = "".join(joint.channels[i][0] for i in rotation_columns)
        index = skeleton.SMPL_JOINT_NAMES.index(joint.name)
        rotations[:, index] = euler_to_matrix(np.radians(block[:, rotation_columns]), axes)
        if index == 0:
            position = {c: block[:, i] for i, c in enumerate(joint.channels) if c.endswith("position")}
            pelvis = joint.offset + np.stack([position.get(c, np.zeros(num_frames)) for c in POSITION_CHANNELS], -1)
            translation = pelvis * unit - skeleton.SMPL_J0
    fps = 1.0 / frame_time
    if abs(fps - round(fps)) < 1e-3:
        fps = float(round(fps))
    return motion.pack_frames(translation, rotations).astype(np.float32), fps
