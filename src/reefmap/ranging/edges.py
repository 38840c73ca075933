"""Class edges of a range-class image: the pixels the sensor model measures from, and how far the true range
at them is from the edge they stand for (`edge_range_errors`), a classifier score that speaks for the map.

Pixel accuracy is dominated by region interiors, while the mapper only reads the top edge of each class
region (docs/architecture.md §5): a classifier that places its bands a few rows off loses little accuracy and lifts or
sinks every map point. The edge range error scores exactly what the default sensor model takes from the
classifier: at each predicted top edge into the next class, the true range minus the class's far edge.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from reefmap.ranging.bins import RangeBins

__all__ = ["EDGE_RANGE_CAP_M", "edge_range_errors", "edge_range_scores", "top_edge_mask"]

EDGE_RANGE_CAP_M = 6.0
"""True ranges (free space: infinite) are capped here before differencing: an edge drawn against open water
counts as this far off, not infinitely."""


def top_edge_mask(labels: NDArray, free_class: int, adjacent_only: bool = False) -> NDArray[np.bool_]:
    """(H, W) bool: pixels that end a run of a non-free class, scanning up, where a farther class starts.

    Args:
        labels: (H, W) int class per pixel, 0 = nearest, `free_class` = no surface, negative = unknown (an
            unknown pixel neither measures nor makes the pixel below it an edge).
        free_class: the free-space class index.
        adjacent_only: only edges into the next class (c -> c + 1). A jump of two or more classes is an
            occlusion boundary (an object's silhouette against a farther background), where the top pixel's
            range is that of the object, not the class's far edge.

    Raises:
        ValueError: if labels is not 2-D.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise ValueError(f"labels: expected (H, W), got shape {lab.shape}")
    mask = np.zeros(lab.shape, dtype=bool)
    above, here = lab[:-1], lab[1:]
    # Row r ends its run when the pixel above (row r - 1) is farther; the top row has nothing above it.
    edge = (above > here) & (here >= 0) & (here < free_class)
    if adjacent_only:
        edge &= above == here + 1
    mask[1:] = edge
    return mask


def edge_range_errors(
    labels: NDArray, range_m: NDArray, bins: RangeBins | None = None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Signed range errors at the top edges into the next class (`top_edge_mask`, adjacent only) of one
    class image: true range (capped at EDGE_RANGE_CAP_M) minus the far edge of the pixel's class.

    A correct edge pixel lies just before its edge, so its error is between minus one pixel's range step
    and 0; a positive error means the classifier ended the region too late (beyond the edge).

    Args:
        labels: (H, W) int classes (predicted, or the truth for reference).
        range_m: (H, W) true range, metres (inf: no surface).
        bins: the range classes (default: the paper's).

    Returns:
        errors (M,) float64 metres and the class of each edge pixel (M,) int64.

    Raises:
        ValueError: shapes that differ or are not 2-D, or NaN ranges.
    """
    bins = bins or RangeBins()
    lab = np.asarray(labels)
    rng = np.asarray(range_m, dtype=np.float64)
    if lab.shape != rng.shape:
        raise ValueError(f"edge_range_errors: labels {lab.shape} and range_m {rng.shape} differ")
    if np.isnan(rng).any():
        raise ValueError("edge_range_errors: NaN in range_m")
    mask = top_edge_mask(lab, bins.free_class, adjacent_only=True)
    classes = lab[mask].astype(np.int64)
    edge_m = np.asarray(bins.edges_m)[classes]
    return np.minimum(rng[mask], EDGE_RANGE_CAP_M) - edge_m, classes


def edge_range_scores(
    errors_m: NDArray, edge_classes: NDArray, frames: int, true_edges: int, bins: RangeBins | None = None
) -> dict[str, object]:
    """Summary of pooled `edge_range_errors` over `frames` frames: median / mean / 90th percentile of the
    absolute error, the bias (mean signed error), the share within a quarter metre, edge pixels per frame
    (predicted, and `true_edges` of the truth labels), and the same per edge (keyed by its range in metres).

    Raises:
        ValueError: errors and classes of different lengths, or no frames.
    """
    bins = bins or RangeBins()
    err = np.asarray(errors_m, dtype=np.float64).ravel()
    cls = np.asarray(edge_classes).ravel()
    if err.shape != cls.shape or frames < 1:
        raise ValueError(f"edge_range_scores: {err.size} errors, {cls.size} classes, {frames} frames")

    def summary(e: NDArray) -> dict[str, object]:
        if e.size == 0:
            return {
                "count": 0,
                "median_abs_m": None,
                "mean_abs_m": None,
                "p90_abs_m": None,
                "bias_m": None,
                "within_0_25_m": None,
            }
        a = np.abs(e)
        return {
            "count": int(e.size),
            "median_abs_m": float(np.median(a)),
            "mean_abs_m": float(a.mean()),
            "p90_abs_m": float(np.percentile(a, 90)),
            "bias_m": float(e.mean()),
            "within_0_25_m": float((a <= 0.25).mean()),
        }

    scores = summary(err)
    scores["edges_per_frame"] = err.size / frames
    scores["true_edges_per_frame"] = true_edges / frames
    scores["per_edge"] = {f"{edge:g}": summary(err[cls == c]) for c, edge in enumerate(bins.edges_m)}
    return scores
