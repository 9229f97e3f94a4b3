"""Small colour models: a diagonal-covariance Gaussian mixture fitted by EM, in numpy.

Used for the person/background band decision and for skin/hair vs clothing. Colours are
compared in CIE Lab (OpenCV's 8-bit encoding scaled to roughly perceptual units), where
skin tones sit in a compact region of a/b whatever the lighting's brightness.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# OpenCV's 8-bit Lab: L in 0..255 (= L * 255/100), a/b offset by 128. Divide L by 2.55 to
# get roughly CIE units, and weight lightness half as much as chroma (shading varies L).
_LAB_SCALE = np.array([0.5 / 2.55, 1.0, 1.0], np.float32)
_LAB_OFFSET = np.array([0.0, 128.0, 128.0], np.float32)
MIN_VARIANCE = 4.0     # (Lab units)^2: keeps a component of a flat colour from collapsing


def lab_features(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (..., 3) float32 scaled Lab (L/2, a, b), roughly perceptual."""
    shape = rgb.shape
    lab = cv2.cvtColor(np.ascontiguousarray(rgb.reshape(-1, 1, 3)), cv2.COLOR_RGB2LAB)
    return ((lab.reshape(-1, 3).astype(np.float32) - _LAB_OFFSET) * _LAB_SCALE).reshape(shape)


@dataclass(frozen=True)
class GaussianMixture:
    """weights (K,), means (K, D), variances (K, D); float64."""

    weights: np.ndarray
    means: np.ndarray
    variances: np.ndarray

    @classmethod
    def fit(cls, samples: np.ndarray, components: int = 4, iterations: int = 12,
            seed: int = 0, max_samples: int = 4000,
            min_variance: float | np.ndarray = MIN_VARIANCE) -> "GaussianMixture":
        """EM from a k-means++-style start.

        Args:
            samples: (S, D) float, S >= 1.
            components: K (reduced when there are fewer distinct samples).
            max_samples: samples are subsampled (seeded) above this count.
            min_variance: floor of every component's variance, scalar or (D,).
        """
        x = np.asarray(samples, np.float64).reshape(len(samples), -1)
        rng = np.random.default_rng(seed)
        if len(x) > max_samples:
            x = x[rng.choice(len(x), max_samples, replace=False)]
        k = int(max(1, min(components, len(np.unique(np.round(x), axis=0)))))
        means = [x[rng.integers(len(x))]]
        for _ in range(1, k):
            d2 = np.min(((x[:, None] - np.array(means)[None]) ** 2).sum(-1), axis=1)
            if d2.sum() <= 0:
                break
            means.append(x[rng.choice(len(x), p=d2 / d2.sum())])
        means = np.array(means)
        k = len(means)
        variances = np.tile(np.maximum(x.var(axis=0), min_variance), (k, 1))
        weights = np.full(k, 1.0 / k)
        for _ in range(iterations):
            resp = _responsibilities(x, weights, means, variances)
            mass = resp.sum(axis=0) + 1e-9
            weights = mass / mass.sum()
            means = (resp.T @ x) / mass[:, None]
            variances = np.maximum((resp.T @ (x ** 2)) / mass[:, None] - means ** 2,
                                   min_variance)
        return cls(weights, means, variances)

    def log_likelihood(self, samples: np.ndarray) -> np.ndarray:
        """(S, D) -> (S,) float64 log density."""
        x = np.asarray(samples, np.float64).reshape(len(samples), -1)
        lj = _log_joint(x, self.weights, self.means, self.variances)
        top = lj.max(axis=1)
        return top + np.log(np.exp(lj - top[:, None]).sum(axis=1))


def _log_joint(x, weights, means, variances) -> np.ndarray:
    """(S, K) log(w_k N(x | mu_k, diag var_k))."""
    inv = 1.0 / variances
    quad = (x ** 2) @ inv.T - 2.0 * x @ (means * inv).T + ((means ** 2) * inv).sum(axis=1)
    return np.log(weights)[None] - 0.5 * (quad + np.log(2 * np.pi * variances).sum(axis=1))


def _responsibilities(x, weights, means, variances) -> np.ndarray:
    lj = _log_joint(x, weights, means, variances)
    lj -= lj.max(axis=1, keepdims=True)
    r = np.exp(lj)
    return r / r.sum(axis=1, keepdims=True)
