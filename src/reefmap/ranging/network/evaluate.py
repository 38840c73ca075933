"""Evaluation of a range estimator on labelled frames, and the image-degradation experiment."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter
from scipy.stats import spearmanr

from reefmap.geometry.camera import PinholeCamera
from reefmap.ranging.edge_shape import column_edge_rows, edge_row_gains
from reefmap.ranging.edges import edge_range_errors, edge_range_scores
from reefmap.ranging.metrics import calibration, confusion_matrix, segmentation_scores
from reefmap.ranging.network.infer import RangeEstimator

__all__ = ["BLUR_KERNELS", "NOISE_LEVELS", "degradation_sweep", "evaluate_estimator"]

NOISE_LEVELS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.3)
BLUR_KERNELS = (1, 3, 5, 9, 15, 21)


def evaluate_estimator(
    estimator: RangeEstimator,
    images: NDArray[np.uint8],
    labels: NDArray[np.uint8],
    batch: int = 4,
    calibration_stride: int = 7,
    ranges_m: NDArray | None = None,
    fov_deg: NDArray | None = None,
) -> dict[str, object]:
    """Segmentation scores (pixel / class accuracy, per-class and mean IoU, confusion matrix), calibration
    (NLL of the true class, ECE), the edge row gains of each inner class edge (`edge_row_gain`, keyed by the
    edge's range in metres: `reefmap.ranging.edge_shape`) and, given the true ranges, the edge range error over
    all frames.

    Args:
        estimator: the model.
        images: (N, H, W, 3) uint8.
        labels: (N, H, W) uint8 true classes.
        batch: frames per inference call.
        calibration_stride: calibration uses every k-th pixel (they are strongly correlated anyway).
        ranges_m: (N, H, W) true ranges, metres (inf: none), or None. With them the scores gain
            `edge_range_error` (`reefmap.ranging.edges.edge_range_scores` of the predicted top edges) and
            `truth_edge_range_error` (the same of the true labels: the one-pixel floor of the score).
        fov_deg: (N,) each frame's horizontal field of view, degrees (NaN: not known), or None. With it the
            estimator is given each frame's camera (a pinhole of that field of view at the frames' size), as the
            pipeline gives its own: a model's familiarity then flattens frames through lenses other than its
            training lens. A frame of unknown lens is given none.

    Raises:
        ValueError: mismatched shapes, or a field of view outside (0, 180) or infinite.
    """
    if images.shape[:3] != labels.shape or (ranges_m is not None and ranges_m.shape != labels.shape):
        shapes = "" if ranges_m is None else f", ranges {ranges_m.shape}"
        raise ValueError(f"evaluate: images {images.shape} and labels {labels.shape}{shapes} differ")
    if fov_deg is not None:
        fov_deg = np.asarray(fov_deg, dtype=np.float64)
        if fov_deg.shape != (len(images),) or not np.all(np.isnan(fov_deg) | ((fov_deg > 0) & (fov_deg < 180))):
            raise ValueError(f"evaluate: fov_deg must be ({len(images)},) angles in (0, 180) degrees")
    c = estimator.num_classes
    bins = estimator.bins
    cm = np.zeros((c, c), dtype=np.int64)
    sampled_p, sampled_t = [], []
    predicted_edges: list[tuple[NDArray, NDArray]] = []
    true_edges: list[tuple[NDArray, NDArray]] = []
    edge_classes = range(1, bins.free_class + 1)
    edge_rows: dict[int, tuple[list[NDArray], list[NDArray]]] = {k: ([], []) for k in edge_classes}
    for start, stop, camera in _batches(images.shape, fov_deg, batch):
        probs = estimator.probabilities(images[start:stop], camera)
        truth = labels[start:stop]
        predicted = probs.argmax(axis=1)
        cm += confusion_matrix(truth, predicted, c)
        flat_p = np.moveaxis(probs, 1, -1).reshape(-1, c)[::calibration_stride]
        sampled_p.append(flat_p)
        sampled_t.append(truth.reshape(-1)[::calibration_stride])
        for k, (predicted_rows, true_rows) in edge_rows.items():
            predicted_rows.append(column_edge_rows(predicted, k))
            true_rows.append(column_edge_rows(truth, k))
        if ranges_m is not None:
            for k in range(len(truth)):
                true_range = ranges_m[start + k]
                predicted_edges.append(edge_range_errors(predicted[k], true_range, bins))
                true_edges.append(edge_range_errors(truth[k], true_range, bins))
    scores = segmentation_scores(cm)
    scores.update(calibration(np.concatenate(sampled_p), np.concatenate(sampled_t)))
    scores["frames"] = int(len(images))
    scores["edge_row_gain"] = {
        f"{bins.edges_m[k - 1]:g}": edge_row_gains(np.concatenate(p), np.concatenate(t))
        for k, (p, t) in edge_rows.items()
    }
    if ranges_m is not None:
        n_true = sum(len(e) for e, _ in true_edges)
        for key, pooled in (("edge_range_error", predicted_edges), ("truth_edge_range_error", true_edges)):
            errors = np.concatenate([e for e, _ in pooled])
            classes = np.concatenate([k for _, k in pooled])
            scores[key] = edge_range_scores(errors, classes, len(images), n_true, bins)
    return scores


def _batches(
    shape: tuple[int, ...], fov_deg: NDArray | None, batch: int
) -> Iterator[tuple[int, int, PinholeCamera | None]]:
    """(start, stop, camera) of runs of at most `batch` consecutive frames with the same field of view."""
    count, height, width = shape[0], shape[1], shape[2]
    start = 0
    while start < count:
        stop = min(start + batch, count)
        if fov_deg is None:
            yield start, stop, None
        else:
            fov = float(fov_deg[start])
            run = fov_deg[start:stop]
            other = np.flatnonzero(~np.isnan(run) if np.isnan(fov) else run != fov)
            stop = start + int(other[0]) if len(other) else stop
            yield start, stop, None if np.isnan(fov) else PinholeCamera.from_fov(width, height, fov)
        start = stop


def _noisy(images: NDArray[np.uint8], sigma: float, rng: np.random.Generator) -> NDArray[np.uint8]:
    x = images.astype(np.float32) / 255.0 + rng.normal(0.0, sigma, images.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def _blurred(images: NDArray[np.uint8], kernel: int) -> NDArray[np.uint8]:
    if kernel <= 1:
        return images
    x = uniform_filter(images.astype(np.float32), size=(1, kernel, kernel, 1), mode="nearest")
    return (x + 0.5).astype(np.uint8)


def degradation_sweep(
    estimator: RangeEstimator,
    images: NDArray[np.uint8],
    seed: int = 0,
    labels: NDArray[np.uint8] | None = None,
) -> dict[str, object]:
    """Mean per-frame range variance under Gaussian noise (sigma on [0, 1] images) and box blur (kernel size),
    and the Spearman correlation of each with the level (the founding paper's Fig. on image quality).

    Args:
        estimator: the model.
        images: (N, H, W, 3) uint8 frames.
        seed: seed of the noise.
        labels: (N, H, W) uint8 true classes: with them each level also gets its pixel accuracy, which says
            whether the variance should rise there (a degradation that costs no accuracy need not).

    Returns:
        {"noise": {"levels", "mean_var_m2", "spearman"[, "pixel_accuracy"]}, "blur": {...}}.

    Raises:
        ValueError: labels of another shape than the images.
    """
    if labels is not None and labels.shape != images.shape[:3]:
        raise ValueError(f"degradation_sweep: labels {labels.shape} do not match images {images.shape}")
    rng = np.random.default_rng(seed)
    out: dict[str, object] = {}
    for name, levels, degrade in (
        ("noise", NOISE_LEVELS, lambda im, lv: _noisy(im, lv, rng)),
        ("blur", BLUR_KERNELS, _blurred),
    ):
        means, accuracies = [], []
        for level in levels:
            per_frame, correct = [], 0
            for k, frame in enumerate(images):
                probs, _, var = estimator.estimate(degrade(frame[None], level))
                per_frame.append(float(var.mean()))
                if labels is not None:
                    correct += int((probs[0].argmax(axis=0) == labels[k]).sum())
            means.append(float(np.mean(per_frame)))
            if labels is not None:
                accuracies.append(correct / max(labels.size, 1))
        rho = spearmanr(levels, means).statistic
        out[name] = {"levels": list(levels), "mean_var_m2": means, "spearman": float(rho)}
        if labels is not None:
            out[name]["pixel_accuracy"] = accuracies
    return out
