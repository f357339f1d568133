"""FID, Dist, BeatAlign and Acc_S (SPEC §5), matching the FACT / Bailando / Robust Dancer code.

- Both feature sets are normalised by the ground-truth mean and population std (+1e-10).
- FID: Fréchet distance of Gaussians fitted with `np.cov` (ddof 1), float64, the real part of
  `scipy.linalg.sqrtm(sigma_gt @ sigma_gen)`; its largest imaginary part is reported.
- Dist: mean pairwise L2 distance between the normalised generated features.
- BeatAlign, motion direction (FACT, the paper): each kinematic beat scores
  exp(-d^2 / (2 sigma^2)) to its nearest music beat; mean over kinematic beats, 0 without any.
- BeatAlign, music direction (Bailando): each music beat scores against its nearest kinematic
  beat, kinematic beats being the minima of the Gaussian-smoothed mean joint speed.
- Acc_S: a linear SVC (C = 1) on normalised [kinetic ‖ manual] features with genre labels.
"""
from __future__ import annotations

import dataclasses
import logging
import warnings

import numpy as np

from rd_jax.data.files import atomic_open

# scipy is imported inside the functions that use it: its import takes 1-2 s on 2 cores, which
# every command importing this module (the demo's included) would otherwise spend first.

log = logging.getLogger(__name__)

NORMALISATION_EPS = 1e-10
SINGULAR_OFFSET = 1e-6  # added to both covariance diagonals when sqrtm is not finite (FACT)


def _feature_matrix(features, name):
    features = np.asarray(features, dtype=np.float64)
    if features.ndim != 2:
        raise ValueError(f"{name}: expected a (num_sequences, dim) feature matrix, got {features.shape}")
    if len(features) < 2:
        raise ValueError(f"{name}: need at least 2 sequences, got {len(features)}")
    if not np.all(np.isfinite(features)):
        raise ValueError(f"{name}: features contain NaN or infinite values")
    return features


def normalise_by_ground_truth(gt, generated):
    """Scale both sets by the GT mean and population std (+1e-10).

    gt (M, D), generated (N, D) -> (gt (M, D), generated (N, D)) float64. Zero-variance GT
    dimensions map GT to 0 and blow up any generated difference, as upstream does.
    """
    gt = _feature_matrix(gt, "ground-truth features")
    generated = _feature_matrix(generated, "generated features")
    if gt.shape[1] != generated.shape[1]:
        raise ValueError(f"feature dimensions differ: ground truth {gt.shape[1]}, generated {generated.shape[1]}")
    mean = gt.mean(axis=0)
    std = gt.std(axis=0) + NORMALISATION_EPS
    return (gt - mean) / std, (generated - mean) / std


@dataclasses.dataclass(frozen=True)
class FrechetResult:
    distance: float
    max_imaginary: float  # largest |imag| of the matrix square root that was dropped
    regularised: bool  # True when SINGULAR_OFFSET had to be added


def frechet_distance(mu1, sigma1, mu2, sigma2) -> FrechetResult:
    """|mu1 - mu2|^2 + tr(S1) + tr(S2) - 2 tr(Re sqrtm(S1 S2)), float64. mu (D,), sigma (D, D)."""
    import scipy.linalg
    mu1, mu2 = np.atleast_1d(np.float64(mu1)), np.atleast_1d(np.float64(mu2))
    sigma1, sigma2 = np.atleast_2d(np.float64(sigma1)), np.atleast_2d(np.float64(sigma2))
    regularised = False
    with warnings.catch_warnings():
        # rank-deficient products (fewer samples than dimensions) are expected here
        warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
        warnings.filterwarnings("ignore", message=".*singular.*")
        with np.errstate(all="ignore"):
            root = scipy.linalg.sqrtm(sigma1 @ sigma2)
            if not np.all(np.isfinite(root)):
                regularised = True
                offset = np.eye(len(sigma1)) * SINGULAR_OFFSET
                root = scipy.linalg.sqrtm((sigma1 + offset) @ (sigma2 + offset))
    if not np.all(np.isfinite(root)):
        raise ValueError("the matrix square root of the covariance product is not finite")
    max_imaginary = float(np.max(np.abs(np.imag(root)))) if np.iscomplexobj(root) else 0.0
    if max_imaginary > 0:
        log.info("FID: dropped imaginary part of the matrix square root, max |imag| = %.3g", max_imaginary)
    diff = mu1 - mu2
    distance = diff @ diff + np.trace(sigma1) + np.trace(sigma2) - 2.0 * np.trace(np.real(root))
    return FrechetResult(float(distance), max_imaginary, regularised)


def fid(normalised_gt, normalised_generated) -> FrechetResult:
    """FID between two already normalised feature sets (M, D) and (N, D)."""
    gt = _feature_matrix(normalised_gt, "ground-truth features")
    generated = _feature_matrix(normalised_generated, "generated features")
    return frechet_distance(gt.mean(axis=0), np.cov(gt, rowvar=False),
                            generated.mean(axis=0), np.cov(generated, rowvar=False))


def average_pairwise_distance(features) -> float:
    """Mean L2 distance over all unordered pairs. (N, D) -> float."""
    import scipy.spatial.distance
    return float(np.mean(scipy.spatial.distance.pdist(_feature_matrix(features, "features"))))


def fid_and_dist(gt, generated) -> dict:
    """Normalise by GT, then {"FID", "Dist", "GT_Dist", "max_imaginary", "regularised"}."""
    normalised_gt, normalised_generated = normalise_by_ground_truth(gt, generated)
    frechet = fid(normalised_gt, normalised_generated)
    return {"FID": frechet.distance, "Dist": average_pairwise_distance(normalised_generated),
            "GT_Dist": average_pairwise_distance(normalised_gt),
            "max_imaginary": frechet.max_imaginary, "regularised": frechet.regularised}


# --- BeatAlign ------------------------------------------------------------------------------

def joint_speed_envelope(joints) -> np.ndarray:
    """Summed joint speed per frame, 0 at frame 0 (FACT). (T, J, 3) -> (T,) float32."""
    joints = np.asarray(joints)
    velocity = np.zeros(joints.shape, dtype=np.float32)
    velocity[1:] = joints[1:] - joints[:-1]
    return np.sum(np.linalg.norm(velocity, axis=-1), axis=-1)


def kinematic_beats(joints, order, root_relative=False) -> np.ndarray:
    """Strict local minima of the summed joint speed within +-order frames. (T, J, 3) -> (T,) bool.

    root_relative subtracts the root joint first (Robust Dancer), so travelling does not count.
    """
    import scipy.signal
    joints = np.asarray(joints)
    if root_relative:
        joints = joints - joints[:, :1]
    envelope = joint_speed_envelope(joints)
    beats = np.zeros(len(envelope), dtype=bool)
    beats[scipy.signal.argrelextrema(envelope, np.less, axis=0, order=order)] = True
    return beats


def _nearest_distances(sources, targets) -> np.ndarray:
    """|source - nearest target| for each source index. (S,), (K,) int -> (S,) float64."""
    return np.min(np.abs(sources[:, None].astype(np.int64) - targets[None, :].astype(np.int64)), axis=1)


def beat_align_motion(music_beats, motion_beats, sigma) -> float:
    """BeatAlign over kinematic beats (FACT direction). One-hots (T,), (T,) -> float in [0, 1].

    0 without kinematic beats; 0 without music beats (no beat can be hit).
    """
    music_index = np.flatnonzero(np.asarray(music_beats))
    motion_index = np.flatnonzero(np.asarray(motion_beats))
    if len(motion_index) == 0 or len(music_index) == 0:
        return 0.0
    distance = _nearest_distances(motion_index, music_index)
    return float(np.mean(np.exp(-(distance ** 2) / (2.0 * sigma ** 2))))


def bailando_kinematic_beats(joints, smoothing_sigma=5.0) -> np.ndarray:
    """Indices of local minima of the Gaussian-smoothed mean joint speed (Bailando).

    (T, J, 3) -> int indices into the T-1 speeds (speed i is between frames i and i+1).
    """
    import scipy.ndimage
    import scipy.signal
    joints = np.asarray(joints, dtype=np.float64)
    speed = np.mean(np.sqrt(np.sum((joints[1:] - joints[:-1]) ** 2, axis=-1)), axis=-1)
    smoothed = scipy.ndimage.gaussian_filter(speed, smoothing_sigma)
    return scipy.signal.argrelextrema(smoothed, np.less)[0]


def beat_align_music(music_beats, joints, sigma=3.0, smoothing_sigma=5.0) -> float:
    """BeatAlign over music beats (Bailando direction). music_beats (T,) one-hot, joints (T, J, 3).

    Music beats are cropped to the T-1 speed samples, as Bailando does. 0 when there are no
    music beats or no kinematic beats.
    """
    motion_index = bailando_kinematic_beats(joints, smoothing_sigma)
    music_index = np.flatnonzero(np.asarray(music_beats)[:len(joints) - 1])
    if len(motion_index) == 0 or len(music_index) == 0:
        return 0.0
    distance = _nearest_distances(music_index, motion_index)
    return float(np.mean(np.exp(-(distance ** 2) / (2.0 * sigma ** 2))))


# --- Acc_S: style accuracy ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class StyleClassifier:
    """A linear SVC on GT-normalised features, stored as plain arrays (no pickle).

    mean, std (D,); coef (C, D) one-vs-rest (C = 1 for two classes); intercept (C,);
    classes (num_classes,) int genre indices.
    """
    mean: np.ndarray
    std: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray
    classes: np.ndarray

    def predict(self, features) -> np.ndarray:
        """(N, D) -> (N,) predicted class labels."""
        features = np.asarray(features, dtype=np.float64)
        scores = ((features - self.mean) / self.std) @ self.coef.T + self.intercept
        if len(self.classes) == 2:
            return self.classes[(scores[:, 0] > 0).astype(int)]
        return self.classes[np.argmax(scores, axis=1)]

    def accuracy(self, features, labels) -> float:
        return float(np.mean(self.predict(features) == np.asarray(labels)))

    def save(self, path):
        """Write an .npz atomically (temp name, then rename), creating its folder."""
        with atomic_open(path) as handle:
            np.savez(handle, mean=self.mean, std=self.std, coef=self.coef,
                     intercept=self.intercept, classes=self.classes)

    @classmethod
    def load(cls, path):
        with np.load(path, allow_pickle=False) as data:
            return cls(**{field.name: data[field.name] for field in dataclasses.fields(cls)})


def train_style_classifier(features, labels, seed=0) -> StyleClassifier:
    """Fit LinearSVC(C = 1) on GT features (M, D) with integer genre labels (M,)."""
    from sklearn.svm import LinearSVC

    features = _feature_matrix(features, "style training features")
    labels = np.asarray(labels)
    if len(np.unique(labels)) < 2:
        raise ValueError("the style classifier needs ground truth of at least 2 genres")
    mean = features.mean(axis=0)
    std = features.std(axis=0) + NORMALISATION_EPS
    svc = LinearSVC(C=1.0, max_iter=20000, random_state=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # convergence warnings: the fit is still usable
        svc.fit((features - mean) / std, labels)
    return StyleClassifier(mean=mean, std=std, coef=svc.coef_.astype(np.float64),
                           intercept=svc.intercept_.astype(np.float64), classes=svc.classes_)
