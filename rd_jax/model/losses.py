"""Training losses (SPEC §3): weighted reconstruction MSEs and a triplet loss on music style.

total = 1 · MSE(rotations) + 0.2 · MSE(root) + 0.02 · MSE(contacts) + 0.1 · triplet(margin 3),
plus, as options (weight 0 in the paper), a velocity term: the MSE of the pose's frame-to-frame
changes, the first from the window's last frame, and a body-speed term: the squared difference of
predicted and target mean rotation-change magnitudes, and an excursion term: the same for the
joints' distance from the window's mean pose.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from rd_jax import motion
from rd_jax.model.config import check_range


@dataclasses.dataclass(frozen=True)
class LossWeights:
    rotation: float = 1.0
    root: float = 0.2
    contact: float = 0.02
    triplet: float = 0.1
    margin: float = 3.0
    # Added to each difference before its norm, as torch's pairwise_distance does (the release: 1e-6).
    triplet_eps: float = 0.0
    # Weight of velocity_loss (0: not computed, as the paper). Frame changes are where a dance's
    # timing is: the rotation MSE barely changes when a predicted accent comes a few frames late.
    velocity: float = 0.0
    # Weight of speed_loss (0: not computed, as the paper). The MSE's best guess of an uncertain
    # future is the average of the dances it could be, which moves less than any of them; fed
    # back frame after frame that damping compounds to a standstill. This term asks the
    # prediction to move as much as the target, whatever its phase.
    speed: float = 0.0
    # Weight of excursion_loss (0: not computed, as the paper). The speed term keeps the body
    # moving, but a dance can move fast and stay in one stance; this asks each predicted pose
    # to stray as far from the window's average pose as the data's does.
    excursion: float = 0.0
    # Weight of floor_loss (0: not computed, as the paper). The root's height and the joint
    # rotations are scored apart; the lowest joint's height, where the body meets the floor,
    # depends on both, and a long rollout with no floor correction lifts it in short bursts.
    floor: float = 0.0

    def __post_init__(self):
        for field in dataclasses.fields(self):
            check_range(self, field.name, 0)


def reconstruction_losses(prediction, target) -> dict:
    """(B, n, 221) predicted and target frames -> {"rotation", "root", "contact"} scalar MSEs.

    Each is the mean squared error over batch, frames and that part's channels.
    """
    if prediction.shape != target.shape or prediction.shape[-1] != motion.FRAME_DIM:
        raise ValueError(f"prediction {prediction.shape} and target {target.shape} must both be "
                         f"(..., {motion.FRAME_DIM})")
    error = jnp.square(prediction.astype(jnp.float32) - target.astype(jnp.float32))
    return {"rotation": jnp.mean(error[..., motion.ROTATIONS]),
            "root": jnp.mean(error[..., motion.ROOT]),
            "contact": jnp.mean(error[..., motion.CONTACTS])}


def frame_changes(frames, previous):
    """(B, n, 221) frames, (B, 221) the frame before them -> (B, n, 221) float32 frame-to-frame
    changes, the first from `previous`."""
    previous = previous[:, None].astype(jnp.float32)
    return jnp.diff(jnp.concatenate([previous, frames.astype(jnp.float32)], axis=1), axis=1)


def velocity_loss(prediction, target, previous, target_previous=None, first_change: bool = True):
    """(B, n, 221) predicted and target frames, (B, 221) the input window's last frame and the
    data's frame before the targets (default: the same) -> the MSE over batch, frames and the
    219 pose channels of the frame_changes, predicted against target; without `first_change`
    only the n − 1 changes between the predicted frames are scored."""
    target_previous = previous if target_previous is None else target_previous
    error = frame_changes(prediction, previous) - frame_changes(target, target_previous)
    return jnp.mean(jnp.square(error[:, 0 if first_change else 1:])[..., :motion.POSE_DIM])


def body_speed(frames, previous, first_change: bool = True):
    """(B, n, 221) frames, (B, 221) the frame before them -> (B,) the mean over the n frames of
    the Euclidean norm of each frame-to-frame change of the 216 rotation channels (the first
    from `previous`; without `first_change` over the n − 1 changes between the frames): how
    much the body moves, not where it is."""
    changes = frame_changes(frames, previous)[:, 0 if first_change else 1:, motion.ROTATIONS]
    return jnp.mean(euclidean_distance(changes, jnp.zeros_like(changes)), axis=1)


def speed_loss(prediction, target, previous, target_previous=None, first_change: bool = True):
    """(B, n, 221) predicted and target frames, (B, 221) the input window's last frame and the
    data's frame before the targets (default: the same) -> the mean over the batch of
    (body_speed(prediction) − body_speed(target))², with or without the `first_change`."""
    target_previous = previous if target_previous is None else target_previous
    return jnp.mean(jnp.square(body_speed(prediction, previous, first_change)
                               - body_speed(target, target_previous, first_change)))


# The 23 joints' local rotations (the root's, 3:12, turn the whole body and carry the tilt
# augmentation's turns, which the prediction is to undo rather than reproduce).
JOINT_ROTATIONS = slice(12, motion.POSE_DIM)


def excursion(frames, window):
    """(B, n, 221) frames, (B, W, 221) the window before them -> (B,) the mean over the n
    frames of the Euclidean distance of their joint rotations (JOINT_ROTATIONS) from the
    window's mean: how far the pose strays from where the dance has just been."""
    centre = jnp.mean(window[..., JOINT_ROTATIONS].astype(jnp.float32), axis=1, keepdims=True)
    poses = frames[..., JOINT_ROTATIONS].astype(jnp.float32)
    return jnp.mean(euclidean_distance(poses, centre), axis=1)  # the centre broadcasts over the frames


def excursion_loss(prediction, target, window, target_window=None):
    """(B, n, 221) predicted and target frames, (B, W, 221) the input window and the data's
    window before the targets (default: the same) -> the mean over the batch of
    (excursion(prediction, window) − excursion(target, target_window))²."""
    target_window = window if target_window is None else target_window
    return jnp.mean(jnp.square(excursion(prediction, window) - excursion(target, target_window)))


def lowest_joint_height(frames):
    """(..., 221) frames -> (...) float32 height (y, m) of each frame's lowest FK joint."""
    return jnp.min(motion.frames_to_joints(frames.astype(jnp.float32))[..., 1], axis=-1)


def floor_loss(prediction, target):
    """(B, n, 221) predicted and target frames -> the MSE over batch and frames of the lowest
    joint's height, predicted against target (m²)."""
    return jnp.mean(jnp.square(lowest_joint_height(prediction) - lowest_joint_height(target)))


def euclidean_distance(a, b, eps: float = 0.0):
    """(..., d), (..., d) -> (...) L2 norm of a − b + eps, with a zero (not NaN) gradient at 0."""
    difference = a - b
    if eps:
        difference = difference + eps
    squared = jnp.sum(jnp.square(difference), axis=-1)
    positive = squared > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, squared, 1.0)), 0.0)


def triplet_loss(anchor, positive, negative, margin: float = 3.0, eps: float = 0.0):
    """mean_b max(‖a − p + eps‖₂ − ‖a − n + eps‖₂ + margin, 0) over (B, d) style vectors -> scalar."""
    anchor, positive, negative = (x.astype(jnp.float32) for x in (anchor, positive, negative))
    return jnp.mean(jnp.maximum(
        euclidean_distance(anchor, positive, eps) - euclidean_distance(anchor, negative, eps) + margin, 0.0))


def pose_loss(prediction, target, weights: LossWeights = LossWeights(), previous=None, target_previous=None,
              first_change: bool = True, window=None, target_window=None):
    """-> (the weighted sum of the pose terms, {"rotation", "root", "contact"[, "velocity"][, "speed"]
    [, "excursion"][, "floor"]}): total_loss without the triplet term (see there)."""
    terms = reconstruction_losses(prediction, target)
    total = weights.rotation * terms["rotation"] + weights.root * terms["root"] + weights.contact * terms["contact"]
    for name, term_loss in (("velocity", velocity_loss), ("speed", speed_loss)):
        weight = getattr(weights, name)
        if weight:
            if previous is None:
                raise ValueError(f"the {name} loss needs the input window's last frame (previous)")
            terms[name] = term_loss(prediction, target, previous, target_previous, first_change)
            total = total + weight * terms[name]
    if weights.excursion:
        if window is None:
            raise ValueError("the excursion loss needs the input window (window)")
        terms["excursion"] = excursion_loss(prediction, target, window, target_window)
        total = total + weights.excursion * terms["excursion"]
    if weights.floor:
        terms["floor"] = floor_loss(prediction, target)
        total = total + weights.floor * terms["floor"]
    return total, terms


def total_loss(prediction, target, anchor_style, positive_style, negative_style,
               weights: LossWeights = LossWeights(), previous=None, target_previous=None, first_change: bool = True,
               window=None, target_window=None):
    """-> (scalar loss, {"rotation", "root", "contact", "triplet", "total"} terms, and
    "velocity" / "speed" / "excursion" / "floor" when their weights are > 0).

    prediction/target (B, n, 221); the three style vectors (B, d) are the music style of the
    music exemplar, of a same-style window (positive) and of another style's window (negative);
    previous (B, 221), the input window's last frame, is needed for the velocity and speed terms;
    the target's frame changes start from target_previous (B, 221), the data's frame before the
    targets, where that is not the window's (a self-fed or noisy window: the data moves on from
    its own frame, and scoring its changes from the model's frame would ask the first predicted
    frame to jump back to the data, which the one-frame-a-step rollout turns into trembling).
    Without `first_change` the velocity and speed terms score only the changes between the
    predicted frames, so a prediction that steps from a drifted window back towards the data is
    not charged for the step (rd_jax.training.config.ObjectiveConfig.free_self_fed_step).
    The excursion term needs the (B, W, 221) input window, and the data's window before the
    targets as target_window where that is not the input's (default: the same).
    """
    pose, terms = pose_loss(prediction, target, weights, previous, target_previous, first_change, window,
                            target_window)
    terms["triplet"] = triplet_loss(anchor_style, positive_style, negative_style, weights.margin,
                                    weights.triplet_eps)
    total = pose + weights.triplet * terms["triplet"]
    terms["total"] = total
    return total, terms
