"""Range classes (docs/architecture.md §4): near [tau_m, 2), mid [2, 3), far [3, 4), free (>= 4 m or no surface).

Ranges are Euclidean distances along the pixel ray. Ranges below tau_m are labelled near (the sensor model
later ignores them). The class ranges r_i used for the moments are the bins' far edges, with free space at
5 m: the paper's maximum variance 2.25 m^2 at a mean of 3.5 m follows from those.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["CLASS_NAMES", "RangeBins", "labels_from_range", "range_moments"]

CLASS_NAMES = ("near", "mid", "far", "free")


@dataclass(frozen=True)
class RangeBins:
    """Bin layout of the range classifier."""

    edges_m: tuple[float, ...] = (2.0, 3.0, 4.0)
    """Upper edges of the finite classes, metres, increasing; the last one starts free space."""

    class_ranges_m: tuple[float, ...] = (2.0, 3.0, 4.0, 5.0)
    """Range r_i representing each class (one more than the edges), metres."""

    min_range_m: float = 0.45
    """tau_m: the shortest range the sensor model trusts, metres."""

    def __post_init__(self) -> None:
        edges = tuple(float(e) for e in self.edges_m)
        ranges = tuple(float(r) for r in self.class_ranges_m)
        if not edges or any(not math.isfinite(e) or e <= 0 for e in edges) or list(edges) != sorted(set(edges)):
            raise ValueError(f"edges_m: need positive, strictly increasing edges, got {self.edges_m}")
        if len(ranges) != len(edges) + 1 or not all(math.isfinite(r) and r > 0 for r in ranges):
            raise ValueError(f"class_ranges_m: need {len(edges) + 1} positive ranges, got {self.class_ranges_m}")
        if not (math.isfinite(self.min_range_m) and 0 <= self.min_range_m < edges[0]):
            raise ValueError(f"min_range_m: must be in [0, {edges[0]}), got {self.min_range_m}")
        object.__setattr__(self, "edges_m", edges)
        object.__setattr__(self, "class_ranges_m", ranges)

    @property
    def num_classes(self) -> int:
        """Number of classes including free space."""
        return len(self.class_ranges_m)

    @property
    def free_class(self) -> int:
        """Index of the free-space class (the last)."""
        return len(self.class_ranges_m) - 1


def labels_from_range(range_m: ArrayLike, bins: RangeBins | None = None) -> NDArray[np.uint8]:
    """Class index of every pixel's true range.

    Args:
        range_m: (...) float ranges along the ray, metres; inf or NaN = no surface (free).
        bins: the bin layout (default the paper's).

    Returns:
        (...) uint8 class indices: 0 near ... free_class.

    Raises:
        ValueError: on negative ranges.
    """
    bins = bins or RangeBins()
    r = np.asarray(range_m, dtype=np.float64)
    if np.any(r < 0):
        raise ValueError("range_m: ranges must be non-negative")
    labels = np.searchsorted(np.asarray(bins.edges_m), np.nan_to_num(r, nan=np.inf), side="right")
    return labels.astype(np.uint8)


def range_moments(probabilities: ArrayLike, bins: RangeBins | None = None) -> tuple[NDArray, NDArray]:
    """Range mean and variance per pixel from class probabilities: mu = sum r_i P_i, var = sum (r_i - mu)^2 P_i.

    Args:
        probabilities: (C, ...) class probabilities (summing to 1 over the first axis).
        bins: the bin layout (default the paper's).

    Returns:
        (mu_m (...), var_m2 (...)) float64 (float32 inputs give float32).

    Raises:
        ValueError: if the first axis is not the number of classes.
    """
    bins = bins or RangeBins()
    p = np.asarray(probabilities)
    if p.ndim < 1 or p.shape[0] != bins.num_classes:
        raise ValueError(f"probabilities: first axis must have {bins.num_classes} classes, got shape {p.shape}")
    dtype = p.dtype if p.dtype in (np.float32, np.float64) else np.float64
    r = np.asarray(bins.class_ranges_m, dtype=dtype).reshape((-1,) + (1,) * (p.ndim - 1))
    mu = np.sum(r * p, axis=0)
    var = np.sum((r - mu) ** 2 * p, axis=0)
    return mu, np.maximum(var, 0)
