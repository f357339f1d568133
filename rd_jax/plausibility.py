"""Physical plausibility of generated frames: planted feet do not slide, the body stands on the floor.

Both are rigid root shifts, so poses and contacts are untouched. They serve the post-hoc foot
lock of exported dances (rd_jax.export.footlock) and the rollout's optional constraints
(rd_jax.generation.rollout), where a corrected frame is what the model sees next. numpy or
jax arrays alike.
"""
from __future__ import annotations

from rd_jax import skeleton

ANKLES = (7, 8)  # left, right: the joints whose contacts are channels 219 and 220 (SPEC §1.2)
HORIZONTAL = (0, 2)  # x and z; y is up
CONTACT_THRESHOLD = 0.5


def planted_shift(ankles_before, ankles_after, contacts_before, contacts_after,
                  threshold: float = CONTACT_THRESHOLD):
    """The horizontal root shift that keeps planted feet in place over one step.

    A foot is planted over the step when its contact is above `threshold` before and after;
    the shift is minus the mean horizontal displacement of the planted ankles (zero when none
    is planted; with both planted each keeps half of their relative slide, as one rigid shift
    cannot fix two feet that move apart).

    ankles_* (..., 2, 3) left/right ankle positions, contacts_* (..., 2) -> (..., 2) x, z shift.
    """
    xp = skeleton._xp(ankles_before, ankles_after, contacts_before, contacts_after)
    planted = ((contacts_before > threshold) & (contacts_after > threshold)).astype(ankles_after.dtype)
    step = (ankles_after - ankles_before)[..., list(HORIZONTAL)]  # (..., 2 feet, 2 axes)
    count = xp.maximum(planted.sum(axis=-1, keepdims=True), 1.0)
    return -(step * planted[..., None]).sum(axis=-2) / count


def floor_shift(joints, floor):
    """(..., 24, 3) joints, floor height (broadcastable to ...) -> (...) vertical root shift that
    puts the lowest joint on the floor (up for a sunken body, down for a floating one)."""
    return floor - joints[..., 1].min(axis=-1)
