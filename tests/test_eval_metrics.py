"""FID, Dist, BeatAlign, Acc_S (SPEC §5): parity with FACT / Bailando / Robust Dancer, properties."""
import itertools

import chex
import numpy as np
import pytest

from rd_jax.evaluation import features, metrics


def feature_sets(joints):
    kinetic = np.stack([features.kinetic_features(j) for j in joints])
    manual = np.stack([features.manual_features(j) for j in joints])
    return kinetic, manual


@pytest.mark.parametrize("protocol", ["fact", "bailando"])
def test_fid_and_dist_match_reference(golden, protocol):
    joints = golden["joints"].astype(np.float64)
    if protocol == "bailando":
        joints = joints - joints[:, :1, :1]  # zero start: frame 0's root joint at the origin
    kinetic, manual = feature_sets(joints)
    gt = golden["is_gt"]
    expected = golden["json"]["fid_dist"][protocol]
    for suffix, values in (("k", kinetic), ("g", manual)):
        result = metrics.fid_and_dist(values[gt], values[~gt])
        np.testing.assert_allclose(result["FID"], expected[f"FID_{suffix}"], rtol=1e-4)
        np.testing.assert_allclose(result["Dist"], expected[f"Dist_{suffix}"], rtol=1e-4)
        assert result["max_imaginary"] < 1e-3


def test_zero_start_changes_only_the_kinetic_numbers(golden):
    fact, bailando = golden["json"]["fid_dist"]["fact"], golden["json"]["fid_dist"]["bailando"]
    assert abs(fact["FID_k"] - bailando["FID_k"]) > 1.0  # so the parity above tells them apart
    np.testing.assert_allclose(fact["FID_g"], bailando["FID_g"], rtol=1e-8)


def test_fid_of_a_set_with_itself_is_zero_and_fid_is_symmetric_in_distribution():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 8))
    normalised, _ = metrics.normalise_by_ground_truth(a, a)
    assert abs(metrics.fid(normalised, normalised).distance) < 1e-8
    b = rng.normal(loc=0.5, size=(200, 8))
    # Gaussians with (almost) equal covariance: FID ~ squared mean difference
    na, nb = metrics.normalise_by_ground_truth(a, b)
    expected = np.sum((na.mean(0) - nb.mean(0)) ** 2)
    assert abs(metrics.fid(na, nb).distance - expected) < 0.2 * expected + 0.5


def slow_frechet(mu1, s1, mu2, s2):
    """Textbook form: tr(S1 + S2 - 2 (S1^½ S2 S1^½)^½) on the PSD square roots."""
    values, vectors = np.linalg.eigh(s1)
    root1 = (vectors * np.sqrt(np.clip(values, 0, None))) @ vectors.T
    middle = root1 @ s2 @ root1
    eigen = np.clip(np.linalg.eigvalsh((middle + middle.T) / 2), 0, None)
    return np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2) - 2 * np.sum(np.sqrt(eigen))


def test_rank_deficient_covariances_and_constant_dimensions_do_not_crash():
    rng = np.random.default_rng(1)
    gt = rng.normal(size=(40, 20))
    generated = rng.normal(size=(5, 20))  # covariance of rank 4 in 20 dimensions
    gt[:, 3] = 2.0  # zero-variance GT dimension
    generated[:, 3] = 2.0
    gt_n, gen_n = metrics.normalise_by_ground_truth(gt, generated)
    np.testing.assert_array_equal(gt_n[:, 3], 0.0)
    result = metrics.fid(gt_n, gen_n)
    assert np.isfinite(result.distance)
    expected = slow_frechet(gt_n.mean(0), np.cov(gt_n, rowvar=False), gen_n.mean(0), np.cov(gen_n, rowvar=False))
    np.testing.assert_allclose(result.distance, expected, rtol=1e-3)
    # two identical generated samples: covariance exactly zero
    degenerate = metrics.fid(gt_n, np.repeat(gen_n[:1], 2, axis=0))
    assert np.isfinite(degenerate.distance)


def test_average_pairwise_distance_matches_loop():
    x = np.random.default_rng(2).normal(size=(9, 5))
    pairs = [np.linalg.norm(x[i] - x[j]) for i, j in itertools.combinations(range(9), 2)]
    np.testing.assert_allclose(metrics.average_pairwise_distance(x), np.mean(pairs), rtol=1e-12)


@pytest.mark.parametrize("gt, generated, message", [
    (np.zeros((1, 4)), np.zeros((3, 4)), "at least 2"),
    (np.zeros((3, 4)), np.zeros((3, 5)), "dimensions differ"),
    (np.zeros((3, 4)), np.full((3, 4), np.nan), "NaN"),
])
def test_bad_feature_sets_raise(gt, generated, message):
    with pytest.raises(ValueError, match=message):
        metrics.fid_and_dist(gt, generated)


def test_beat_align_fact_matches_reference(golden):
    scores = [metrics.beat_align_motion(beats, metrics.kinematic_beats(joints, order=10), sigma=3.0)
              for joints, beats in zip(golden["joints"], golden["music_beats_60fps"])]
    np.testing.assert_allclose(scores, golden["beat_align_fact"], atol=1e-6)
    assert np.ptp(scores) > 0.1


def test_beat_align_bailando_matches_reference(golden):
    scores = [metrics.beat_align_music(beats, joints, sigma=3.0, smoothing_sigma=5.0)
              for joints, beats in zip(golden["joints"], golden["music_beats_60fps"])]
    np.testing.assert_allclose(scores, golden["beat_align_bailando"], atol=1e-6)


def test_beat_align_robustdancer_matches_reference(golden):
    scores = []
    for joints, bpm in zip(golden["joints"], golden["bpm"]):
        joints20 = joints[::3]
        beats = np.zeros(len(joints20), dtype=bool)
        beats[np.clip(np.round(np.arange(0, len(joints20) / 20, 60 / bpm) * 20).astype(int), 0, len(joints20) - 1)] = True
        motion_beats = metrics.kinematic_beats(joints20, order=3, root_relative=True)
        scores.append(metrics.beat_align_motion(beats, motion_beats, sigma=1.0))
    np.testing.assert_allclose(scores, golden["beat_align_robustdancer"], atol=1e-6)


def test_kinematic_beats_are_strict_interior_minima():
    speed = np.array([0, 5, 4, 3, 4, 5, 5, 2, 2, 6, 1, 7], dtype=float)
    joints = np.zeros((len(speed) + 1, 24, 3))
    joints[1:, :, 0] = np.cumsum(speed)[:, None] / 24.0  # summed speed of frame t = speed[t-1]
    beats = metrics.kinematic_beats(joints, order=1)
    chex.assert_shape(beats, (13,))
    np.testing.assert_array_equal(np.flatnonzero(beats), [4, 11])  # plateau 2,2 is not strict


def test_beat_align_edge_cases():
    music = np.zeros(50, dtype=bool)
    music[[10, 30]] = True
    motion = np.zeros(50, dtype=bool)
    assert metrics.beat_align_motion(music, motion, 3.0) == 0.0
    motion[[10, 33]] = True
    expected = (1.0 + np.exp(-9 / 18)) / 2
    np.testing.assert_allclose(metrics.beat_align_motion(music, motion, 3.0), expected)
    assert metrics.beat_align_motion(np.zeros(50, bool), motion, 3.0) == 0.0
    assert metrics.beat_align_music(np.zeros(50, bool), np.random.default_rng(0).normal(size=(50, 24, 3)), 3.0) == 0.0


def test_style_classifier_learns_save_load_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    centres = rng.normal(scale=4.0, size=(3, 104))
    labels = np.repeat([0, 4, 9], 20)
    x = centres[np.repeat(np.arange(3), 20)] + rng.normal(size=(60, 104))
    classifier = metrics.train_style_classifier(x, labels)
    assert classifier.accuracy(x, labels) == 1.0
    test = centres[[0, 1, 2]] + rng.normal(size=(3, 104))
    path = tmp_path / "not_yet" / "style.npz"  # the folder is created
    classifier.save(path)
    loaded = metrics.StyleClassifier.load(path)
    np.testing.assert_array_equal(loaded.predict(test), classifier.predict(test))
    np.testing.assert_array_equal(loaded.predict(test), [0, 4, 9])
    # the stored linear model reproduces scikit-learn's own decision
    from sklearn.svm import LinearSVC
    svc = LinearSVC(C=1.0, max_iter=20000, random_state=0).fit((x - classifier.mean) / classifier.std, labels)
    np.testing.assert_array_equal(svc.predict((test - classifier.mean) / classifier.std), loaded.predict(test))


def test_style_classifier_two_classes_and_single_class():
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.normal(-3, 1, (10, 6)), rng.normal(3, 1, (10, 6))])
    labels = np.repeat([2, 7], 10)
    classifier = metrics.train_style_classifier(x, labels)
    chex.assert_shape(classifier.coef, (1, 6))
    np.testing.assert_array_equal(classifier.predict(x), labels)
    with pytest.raises(ValueError, match="at least 2 genres"):
        metrics.train_style_classifier(x, np.zeros(20, int))
