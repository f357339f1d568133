"""rd_jax.generation.corrections against the plain numpy references of tests/numpy_corrections.py
(float64, frame by frame), on random poses where each correction has work to do."""
import functools

import chex
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_corrections as ref
from model_testing import small_config
from rd_jax.generation import corrections

ATOL = 2e-5  # float32 against float64


def clear_of_thresholds(frames):
    """No toe within 0.1 mm of the 3 cm floor-contact height (float32 and float64 agree on each)."""
    for frame in frames:
        joints = ref.joints_of(frame)
        heights = joints[list(ref.TOES), 1] - joints[:, 1].min()
        assert np.abs(heights - ref.FLOOR_CONTACT_M).min() > 1e-4


def standing_pairs(rng, count, slide=0.1):
    """(previous (count, 221), new (count, 221)): low-spread poses (feet often on the floor) and a
    slid, nudged copy of each."""
    previous = ref.random_frames(rng, count, spread=0.15, lean_deg=10.0)
    new = ref.random_frames(rng, count, base=previous, slide=slide)
    clear_of_thresholds(np.concatenate([previous, new]))
    return previous, new


def test_limit_joints_equals_the_reference_and_holds_each_joint_within_its_angle():
    rng = np.random.default_rng(0)
    frames = ref.random_frames(rng, 6, spread=0.5).reshape(2, 3, 221)
    means = np.stack([ref.exp_map(rng.normal(0, 0.2, 3)) for _ in range(24)])
    max_angles = rng.uniform(0.2, 0.8, 24)
    max_angles[0] = np.pi
    out = np.asarray(corrections.limit_joints(jnp.asarray(frames), jnp.asarray(means, jnp.float32),
                                              jnp.asarray(max_angles, jnp.float32)))
    chex.assert_shape(out, (2, 3, 221))
    expected = np.stack([ref.limit_joints(f, means, max_angles) for f in frames.reshape(6, 221)]).reshape(2, 3, 221)
    np.testing.assert_allclose(out, expected, atol=ATOL)
    angles = np.array([[np.linalg.norm(ref.log_map(means[j].T @ ref.rotations_of(f)[j])) for j in range(24)]
                       for f in frames.reshape(6, 221)])
    assert (angles > max_angles + 0.05).sum() > 20  # many joints turned back ...
    assert (angles < max_angles - 0.05).sum() > 10  # ... and some left as they were
    limited = np.array([[np.linalg.norm(ref.log_map(means[j].T @ ref.rotations_of(f)[j])) for j in range(24)]
                        for f in out.reshape(6, 221)])
    np.testing.assert_allclose(limited, np.minimum(angles, max_angles), atol=1e-4)
    np.testing.assert_array_equal(out[..., :3], frames[..., :3])
    np.testing.assert_array_equal(out[..., 219:], frames[..., 219:])


def test_joint_limits_from_the_models_statistics_equal_the_reference():
    rng = np.random.default_rng(1)
    mean = np.concatenate([rng.normal(size=3), (np.eye(3) + rng.normal(0, 0.1, (24, 3, 3))).ravel(), [0.5, 0.5]])
    std = rng.uniform(0.01, 0.3, 221)
    config = small_config(motion_mean=tuple(mean), motion_std=tuple(std))
    means, limits = corrections.joint_limits(config, 2.0)
    chex.assert_shape([means, limits], [(24, 3, 3), (24,)])
    expected_means, expected_limits = ref.joint_limits(mean, std, 2.0)
    np.testing.assert_allclose(means, expected_means, atol=1e-6)
    np.testing.assert_allclose(limits, expected_limits, rtol=1e-6)
    assert corrections.joint_limits(config, 0.0) is None
    with pytest.raises(ValueError, match="motion statistics"):
        corrections.joint_limits(small_config(), 2.0)


def test_stand_upright_equals_the_reference_and_turns_only_leans_beyond_the_limit():
    rng = np.random.default_rng(2)
    frames = ref.random_frames(rng, 8, lean_deg=50.0)
    out = np.asarray(corrections.stand_upright(jnp.asarray(frames.reshape(2, 4, 221)), 20.0)).reshape(8, 221)
    chex.assert_shape(out, (8, 221))
    np.testing.assert_allclose(out, np.stack([ref.stand_upright(f, 20.0) for f in frames]), atol=ATOL)
    before, after = np.array([ref.tilt_deg(f) for f in frames]), np.array([ref.tilt_deg(f) for f in out])
    leaning = before > 20.0
    assert 2 <= leaning.sum() <= 6
    np.testing.assert_allclose(after[leaning], 20.0, atol=1e-3)
    np.testing.assert_array_equal(out[~leaning], frames[~leaning])
    np.testing.assert_array_equal(out[:, 12:], frames[:, 12:])  # only the global orientation turns
    np.testing.assert_allclose(np.stack([ref.joints_of(f)[0] for f in out]),
                               np.stack([ref.joints_of(f)[0] for f in frames]), atol=1e-6)  # about the pelvis


@pytest.mark.parametrize("predicted, floor_feet", [(True, False), (False, True), (True, True)])
def test_plant_equals_the_reference(predicted, floor_feet):
    rng = np.random.default_rng(3)
    previous, new = standing_pairs(rng, 8)
    out, joints = corrections.plant(jnp.asarray(new), jnp.asarray(previous), predicted=predicted, on_floor=floor_feet)
    chex.assert_shape([out, joints], [(8, 221), (8, 24, 3)])
    expected = np.stack([ref.plant(n, p, predicted, floor_feet) for n, p in zip(new, previous)])
    np.testing.assert_allclose(out, expected, atol=ATOL)
    np.testing.assert_allclose(joints, np.stack([ref.joints_of(f) for f in expected]), atol=ATOL)
    moved = np.abs(expected[:, [0, 2]] - new[:, [0, 2]]).max(axis=1) > 1e-3
    assert moved.any() and (floor_feet or not moved.all())  # predicted contacts: some frames have none planted
    np.testing.assert_array_equal(np.asarray(out)[:, [1] + list(range(3, 221))], new[:, [1] + list(range(3, 221))])


def test_put_on_floor_equals_the_reference():
    rng = np.random.default_rng(4)
    frames = ref.random_frames(rng, 6).reshape(3, 2, 221)
    floor = np.array([0.0, 0.1, -0.2])
    out = np.asarray(corrections.put_on_floor(jnp.asarray(frames), jnp.asarray(floor[:, None], jnp.float32)))
    chex.assert_shape(out, (3, 2, 221))
    expected = np.stack([[ref.put_on_floor(f, floor[b]) for f in frames[b]] for b in range(3)])
    np.testing.assert_allclose(out, expected, atol=ATOL)
    lowest = np.array([[ref.joints_of(f)[:, 1].min() for f in row] for row in out])
    np.testing.assert_allclose(lowest, np.broadcast_to(floor[:, None], (3, 2)), atol=ATOL)


FLAG_SETS = [dict(ground=True), dict(plant_feet=True), dict(plant_floor_feet=True, ground=True),
             dict(upright_deg=12.0, plant_feet=True), dict(limits=True, upright_deg=12.0),
             dict(ground=True, plant_feet=True, plant_floor_feet=True, upright_deg=12.0, limits=True)]


@pytest.mark.parametrize("flags", FLAG_SETS, ids=["-".join(f) for f in FLAG_SETS])
def test_constrain_frames_equals_the_reference_chain_frame_by_frame(flags):
    """A step of 4 new frames, each corrected after the corrected one before it."""
    rng = np.random.default_rng(5)
    batch, steps = 2, 4
    previous, first = standing_pairs(rng, batch)
    frames = [first]
    for _ in range(steps - 1):
        frames.append(ref.random_frames(rng, batch, base=frames[-1], slide=0.1))
    new = np.stack(frames, axis=1)  # (B, S, 221)
    clear_of_thresholds(new.reshape(-1, 221))
    floor = np.array([0.02, -0.05])
    means = np.stack([ref.exp_map(rng.normal(0, 0.1, 3)) for _ in range(24)])
    max_angles = np.concatenate([[np.pi], rng.uniform(0.1, 0.3, 23)])
    kwargs = {"ground": False, "plant_feet": False, **flags}
    limits = (means, max_angles) if kwargs.pop("limits", False) else None
    jax_limits = None if limits is None else tuple(jnp.asarray(a, jnp.float32) for a in limits)
    constrain = functools.partial(corrections.constrain_frames, limits=jax_limits, **kwargs)
    out = np.asarray(constrain(jnp.asarray(new), jnp.asarray(previous), jnp.asarray(floor, jnp.float32)))
    chex.assert_shape(out, (batch, steps, 221))
    chex.assert_type(out, np.float32)
    for b in range(batch):
        expected = ref.constrain(new[b], previous[b], floor[b], limits=limits, **kwargs)
        np.testing.assert_allclose(out[b], expected, atol=ATOL, err_msg=f"dance {b}")
    assert np.abs(out - new).max() > 1e-2  # there was something to correct
    # the frames at once are the frames one at a time, each after the one corrected before it
    one_by_one, before = [], jnp.asarray(previous)
    for s in range(steps):
        before = constrain(jnp.asarray(new[:, s:s + 1]), before, jnp.asarray(floor, jnp.float32))[:, 0]
        one_by_one.append(np.asarray(before))
    np.testing.assert_allclose(out, np.stack(one_by_one, axis=1), atol=1e-6)


def test_no_correction_returns_the_frames_themselves():
    frames = jnp.ones((1, 2, 221))
    assert corrections.constrain_frames(frames, frames[:, 0], jnp.zeros(1), ground=False, plant_feet=False) is frames
