"""AIST++ kinetic and manual features (SPEC §5): parity with the upstream reference, invariants."""
import chex
import numpy as np
import pytest

from rd_jax.evaluation import features


def assert_close_features(actual, expected):
    """1e-5 relative or 1e-6 absolute, element by element."""
    error = np.abs(actual.astype(np.float64) - expected.astype(np.float64))
    ok = (error <= 1e-5 * np.abs(expected)) | (error <= 1e-6)
    assert ok.all(), f"{np.sum(~ok)} values differ, worst at {np.unravel_index(np.argmax(error), error.shape)}"


def test_kinetic_features_match_aistpp_reference(golden):
    computed = np.stack([features.kinetic_features(joints) for joints in golden["joints"]])
    chex.assert_shape(computed, (56, 72))
    chex.assert_type(computed, np.float32)
    assert_close_features(computed, golden["kinetic"])


def test_manual_features_match_aistpp_reference(golden):
    computed = np.stack([features.manual_features(joints) for joints in golden["joints"]])
    chex.assert_shape(computed, (56, 32))
    chex.assert_type(computed, np.float32)
    assert_close_features(computed, golden["manual"])
    # the synthetic set exercises most relations, so the parity above is not vacuous
    assert np.sum(computed.std(axis=0) > 0) >= 20


def test_reference_lengths_are_the_smpl_male_ones_of_the_spec():
    np.testing.assert_allclose(
        [features.HUMERUS_LENGTH, features.SHOULDER_WIDTH, features.HIP_WIDTH],
        [0.2568381, 0.3908484, 0.1192471], atol=1e-7)


def slow_kinetic(positions, variant):
    """Frame-by-frame transcription of the upstream definitions (±2 window, dt = 1/60)."""
    dt, count = 1.0 / 60.0, len(positions)
    out = []
    for joint in range(positions.shape[1]):
        horizontal = vertical = energy = 0.0
        for i in range(1, count):
            velocity, used = np.zeros(3), 0
            for j in range(-2, 3):
                if i + j - 1 >= 0 and i + j < count:
                    velocity += positions[i + j, joint] - positions[i + j - 1, joint]
                    used += 1
            velocity /= used * dt
            horizontal += velocity[0] ** 2 + velocity[2] ** 2
            vertical += velocity[1] ** 2
            acceleration, used = np.zeros(3), 0
            for j in range(-2, 3):
                k = i + j
                if k - 1 >= 0 and k + 1 < count:
                    v2 = (positions[k + 1, joint] - positions[k, joint]) / dt
                    if variant == "aistpp":
                        v1 = positions[k, joint] - positions[k - 1, joint] / dt
                    else:
                        v1 = (positions[k, joint] - positions[k - 1, joint]) / dt
                    acceleration += (v2 - v1) / dt
                    used += 1
            energy += np.linalg.norm(acceleration / used)
        out += [horizontal / (count - 1), vertical / (count - 1), energy / (count - 1)]
    return np.array(out)


@pytest.mark.parametrize("variant", features.KINETIC_VARIANTS)
@pytest.mark.parametrize("count", [3, 4, 7, 30])
def test_kinetic_matches_slow_reference_including_short_sequences(variant, count):
    positions = np.random.default_rng(count).normal(size=(count, 24, 3))
    np.testing.assert_allclose(features.kinetic_features(positions, variant),
                               slow_kinetic(positions, variant), rtol=2e-6)


def test_fixed_variant_differs_only_in_energy_and_is_translation_invariant(golden):
    joints = golden["joints"][0].astype(np.float64)
    shifted = joints + np.array([3.0, 0.5, -2.0])
    bugged = features.kinetic_features(joints).reshape(24, 3)
    fixed = features.kinetic_features(joints, "fixed").reshape(24, 3)
    np.testing.assert_array_equal(bugged[:, :2], fixed[:, :2])
    assert not np.allclose(bugged[:, 2], fixed[:, 2])
    np.testing.assert_allclose(features.kinetic_features(shifted, "fixed"), fixed.reshape(-1), rtol=1e-4, atol=1e-3)
    # the upstream bug makes "energy" depend on absolute position
    assert not np.allclose(features.kinetic_features(shifted)[2::3], bugged[:, 2], rtol=1e-2)


def test_manual_features_ignore_translation_and_frame_order_of_averaging(golden):
    joints = golden["joints"][3].astype(np.float64)
    per_frame = features.manual_frame_features(joints)
    chex.assert_shape(per_frame, (239, 32))
    assert per_frame.dtype == bool
    np.testing.assert_allclose(features.manual_features(joints), per_frame.mean(axis=0), rtol=1e-6)
    np.testing.assert_array_equal(features.manual_frame_features(joints + np.array([1.0, 2.0, -3.0])), per_frame)


def test_static_pose_has_zero_kinetic_energy_and_no_fast_relations(golden):
    joints = np.repeat(golden["joints"][0][:1], 10, axis=0)
    kinetic = features.kinetic_features(joints).reshape(24, 3)
    np.testing.assert_array_equal(kinetic[:, :2], 0.0)
    fast = [i for i, (kind, _, _) in enumerate(features.MANUAL_RELATIONS) if kind == "fast"]
    np.testing.assert_array_equal(features.manual_features(joints)[fast], 0.0)


@pytest.mark.parametrize("joints, message", [
    (np.zeros((10, 23, 3)), "shape"),
    (np.zeros((10, 72)), "shape"),
    (np.zeros((2, 24, 3)), "at least 3 frames"),
    (np.full((10, 24, 3), np.nan), "NaN"),
])
def test_bad_joints_raise_clear_errors(joints, message):
    with pytest.raises(ValueError, match=message):
        features.motion_features(joints)
    with pytest.raises(ValueError, match="variant"):
        features.kinetic_features(np.zeros((10, 24, 3)), "other")
