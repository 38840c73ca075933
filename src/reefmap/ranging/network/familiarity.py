"""Familiarity: how far an image lies from the frames the network was trained on, and how much that flattens its
class probabilities.

A temperature fitted on the training distribution's own validation frames says how sure the network is on frames
like those; on frames unlike them (real water, another lens, another camera pose) the same network is confidently
wrong (FLSea: ECE 0.32 at pixel accuracy 0.33, docs/ranging.md). Each image gets a distance, the Mahalanobis
distance of the frame-mean of its deepest encoder features from their mean over simulated reference frames (as
Lee et al., "A Simple Unified Framework for Detecting Out-of-Distribution Samples and Adversarial Attacks",
NeurIPS 2018, on a network's penultimate features), and the calibrated logits are multiplied by

    g(d) = 1 / (1 + rate * max(0, d - onset))

    g(d, f) = 1 / (1 + rate * max(0, d - onset) + lens_rate * |ln(f / f_train)|)

so that an image as familiar as the reference frames keeps its probabilities and a stranger one tends to uniform.
The second term is the lens: a network that reads range from where a surface lies in the frame is tied to its
training lens (through a 40 deg lens far surfaces look near, docs/ranging.md), and the lens is known wherever the
camera is calibrated: f is the camera's horizontal focal length at the model's input size, f_train the training
frames'. Feature statistics alone miss most of that shift (simulator frames of other lenses and poses lie at
nearly the training frames' distances and score 0.6 instead of 0.85).

`onset` is the largest distance (a quantile, by choice) of held-out frames of the training distribution; the two rates
minimise the NLL of simulated frames pushed off that distribution (wide colour casts, grey-world balance, other
lenses and poses), never of real frames. Pure numpy: fitting and applying need no PyTorch. The exported graphs
apply the feature term, which needs only the image (`reefmap.ranging.network.infer`); `RangeEstimator` applies
the lens term where it is given the camera.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import minimize
from scipy.special import log_softmax

__all__ = ["Familiarity", "fit_rates", "flattening", "lens_distance", "reference_statistics"]


@dataclass(frozen=True, eq=False)
class Familiarity:
    """An image's feature distance and the flattening it earns."""

    feature_mean: NDArray[np.float64]
    """(F,) mean frame-mean feature of the reference frames."""
    whitening: NDArray[np.float64]
    """(F, F) W with W^T W the features' shrunk precision: d = |W (f - mean)|."""
    onset: float
    """Distance up to which the probabilities are left as they are (dimensionless)."""
    rate: float
    """Flattening per unit of feature distance beyond the onset (>= 0; 0: none)."""
    training_focal_px: float = 1.0
    """f_train: the training frames' horizontal focal length at the model's input size (pixels, > 0)."""
    lens_rate: float = 0.0
    """Flattening per unit of |ln(f / f_train)| (>= 0; 0: the lens is not looked at)."""

    def __post_init__(self) -> None:
        mean = np.asarray(self.feature_mean, dtype=np.float64)
        whitening = np.asarray(self.whitening, dtype=np.float64)
        if mean.ndim != 1 or whitening.shape != (len(mean), len(mean)) or len(mean) == 0:
            raise ValueError(
                f"familiarity: expected an (F,) mean and an (F, F) whitening, got {mean.shape} and {whitening.shape}"
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(whitening))):
            raise ValueError("familiarity: the mean and the whitening must be finite")
        for name in ("onset", "rate", "lens_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"familiarity: {name} must be finite and >= 0, got {value}")
        if not (math.isfinite(self.training_focal_px) and self.training_focal_px > 0):
            raise ValueError(f"familiarity: training_focal_px must be finite and > 0, got {self.training_focal_px}")
        object.__setattr__(self, "feature_mean", mean)
        object.__setattr__(self, "whitening", whitening)

    @property
    def num_features(self) -> int:
        """F, the feature count the distance expects."""
        return len(self.feature_mean)

    def distance(self, features: ArrayLike) -> NDArray[np.float64]:
        """(N,) distances of (N, F) frame-mean features.

        Raises:
            ValueError: features not (N, F) or not finite.
        """
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != self.num_features:
            raise ValueError(f"familiarity: expected (N, {self.num_features}) features, got {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError("familiarity: features must be finite")
        return np.linalg.norm((f - self.feature_mean) @ self.whitening.T, axis=1)

    def scale(self, distance: ArrayLike, focal_px: ArrayLike | None = None) -> NDArray[np.float64]:
        """g(d, f) in (0, 1], elementwise, of distances and (broadcast with them) horizontal focal lengths at the
        model's input size; without focal lengths the lens term is left out (g(d), what the graphs compute).

        Raises:
            ValueError: a focal length that is not finite and > 0.
        """
        lens = 0.0 if focal_px is None else lens_distance(focal_px, self.training_focal_px)
        return flattening(np.asarray(distance, dtype=np.float64), self.onset, self.rate, lens, self.lens_rate)

    def to_dict(self) -> dict:
        """Plain lists and floats (stored in range_net.pt, read back without pickle)."""
        return {
            "feature_mean": self.feature_mean.tolist(),
            "whitening": self.whitening.tolist(),
            "onset": float(self.onset),
            "rate": float(self.rate),
            "training_focal_px": float(self.training_focal_px),
            "lens_rate": float(self.lens_rate),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Familiarity:
        """From `to_dict`'s output.

        Raises:
            ValueError: not a mapping, missing or unknown keys, or invalid values.
        """
        keys = {"feature_mean", "whitening", "onset", "rate", "training_focal_px", "lens_rate"}
        if not isinstance(data, dict) or set(data) != keys:
            found = sorted(data) if isinstance(data, dict) else type(data).__name__
            raise ValueError(f"familiarity: expected the keys {sorted(keys)}, got {found}")
        try:
            return cls(
                np.asarray(data["feature_mean"], dtype=np.float64),
                np.asarray(data["whitening"], dtype=np.float64),
                float(data["onset"]),
                float(data["rate"]),
                float(data["training_focal_px"]),
                float(data["lens_rate"]),
            )
        except (TypeError, ValueError) as exc:
            raise ValueError(f"familiarity: invalid values ({exc})") from exc


def flattening(
    distance: NDArray[np.float64], onset: float, rate: float, lens: ArrayLike = 0.0, lens_rate: float = 0.0
) -> NDArray[np.float64]:
    """g = 1 / (1 + rate * max(0, distance - onset) + lens_rate * lens), elementwise (broadcast)."""
    return 1.0 / (1.0 + rate * np.maximum(0.0, distance - onset) + lens_rate * np.asarray(lens, dtype=np.float64))


def lens_distance(focal_px: ArrayLike, training_focal_px: float) -> NDArray[np.float64]:
    """|ln(f / f_train)| of horizontal focal lengths at the model's input size, elementwise.

    Raises:
        ValueError: a focal length that is not finite and > 0.
    """
    f = np.asarray(focal_px, dtype=np.float64)
    if not (np.all(np.isfinite(f)) and np.all(f > 0)):
        raise ValueError(f"familiarity: focal lengths must be finite and > 0, got {f}")
    return np.abs(np.log(f / training_focal_px))


def reference_statistics(features: ArrayLike, shrinkage: float = 0.01) -> tuple[NDArray, NDArray]:
    """(mean (F,), whitening (F, F)) of reference frame-mean features (N, F): the covariance shrunk toward
    `shrinkage` times its mean variance on the diagonal (C + s tr(C) / F I; a few hundred frames do not pin
    down all F^2 / 2 covariances), W = L^T with L L^T = C^-1 (Cholesky), so |W (f - mean)| is the Mahalanobis
    distance.

    Raises:
        ValueError: fewer than two frames, non-finite features, shrinkage not > 0, or features without spread.
    """
    f = np.asarray(features, dtype=np.float64)
    if f.ndim != 2 or len(f) < 2:
        raise ValueError(f"reference_statistics: expected (N >= 2, F) features, got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError("reference_statistics: features must be finite")
    if not (math.isfinite(shrinkage) and shrinkage > 0):
        raise ValueError(f"reference_statistics: shrinkage must be > 0, got {shrinkage}")
    covariance = np.cov(f.T).reshape(f.shape[1], f.shape[1])
    spread = float(np.trace(covariance)) / f.shape[1]
    if not spread > 0:
        raise ValueError("reference_statistics: the reference features do not vary")
    covariance += shrinkage * spread * np.eye(f.shape[1])
    lower = np.linalg.cholesky(np.linalg.inv(covariance))
    return f.mean(axis=0), lower.T


def fit_rates(
    logits: ArrayLike, labels: ArrayLike, distance: ArrayLike, lens: ArrayLike, onset: float
) -> tuple[float, float]:
    """(rate, lens_rate) minimising the mean NLL of `labels` under softmax(g logits).

    Args:
        logits: (M, C) calibrated logits of labelled pixels.
        labels: (M,) true classes in [0, C).
        distance: (M,) the feature distance of each pixel's image.
        lens: (M,) |ln(f / f_train)| of each pixel's image (`lens_distance`).
        onset: g's onset.

    Raises:
        ValueError: shapes, non-finite values or labels out of range.
    """
    z = np.asarray(logits, dtype=np.float64)
    y = np.asarray(labels)
    d = np.asarray(distance, dtype=np.float64)
    s = np.asarray(lens, dtype=np.float64)
    if z.ndim != 2 or len(z) == 0 or any(a.shape != (len(z),) for a in (y, d, s)):
        raise ValueError(
            f"fit_rates: expected (M, C), (M,), (M,), (M,), got {z.shape}, {y.shape}, {d.shape}, {s.shape}"
        )
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(d)) and np.all(np.isfinite(s)) and math.isfinite(onset)):
        raise ValueError("fit_rates: logits, distances, lens distances and onset must be finite")
    if y.min() < 0 or y.max() >= z.shape[1]:
        raise ValueError(f"fit_rates: labels must lie in [0, {z.shape[1]}), got [{y.min()}, {y.max()}]")
    rows = np.arange(len(y))

    def nll(log_rates: NDArray) -> float:
        g = flattening(d, onset, math.exp(log_rates[0]), s, math.exp(log_rates[1]))
        return -float(np.mean(log_softmax(z * g[:, None], axis=1)[rows, y]))

    # in log rates, bounded: 1e-4 is no flattening at any distance seen, 100 all but uniform just past the onset
    bounds = [(math.log(1e-4), math.log(100.0))] * 2
    result = minimize(nll, np.log([0.05, 0.5]), method="Powell", bounds=bounds)
    return math.exp(float(result.x[0])), math.exp(float(result.x[1]))
