"""Segmentation and calibration metrics of the range classifier (docs/architecture.md §4)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["calibration", "confusion_matrix", "segmentation_scores"]


def confusion_matrix(labels: ArrayLike, predictions: ArrayLike, num_classes: int) -> NDArray[np.int64]:
    """(C, C) counts: rows are true classes, columns predicted classes.

    Raises:
        ValueError: if the shapes differ or a class index is out of range.
    """
    t = np.asarray(labels).ravel().astype(np.int64)
    p = np.asarray(predictions).ravel().astype(np.int64)
    if t.shape != p.shape:
        raise ValueError(f"confusion_matrix: labels {t.shape} and predictions {p.shape} differ")
    if t.size and (t.min() < 0 or t.max() >= num_classes or p.min() < 0 or p.max() >= num_classes):
        raise ValueError(f"confusion_matrix: class indices must be in [0, {num_classes})")
    return np.bincount(t * num_classes + p, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def segmentation_scores(confusion: ArrayLike) -> dict[str, object]:
    """Pixel accuracy (the paper's "mean accuracy"), mean class accuracy, per-class and mean IoU.

    Classes absent from both truth and prediction are left out of the means (their IoU is NaN).

    Raises:
        ValueError: if the matrix is not square.
    """
    cm = np.asarray(confusion, dtype=np.float64)
    if cm.ndim != 2 or cm.shape[0] != cm.shape[1]:
        raise ValueError(f"segmentation_scores: need a square matrix, got {cm.shape}")
    tp = np.diag(cm)
    true_count = cm.sum(axis=1)
    pred_count = cm.sum(axis=0)
    union = true_count + pred_count - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        class_acc = np.where(true_count > 0, tp / true_count, np.nan)
        iou = np.where(union > 0, tp / union, np.nan)
    total = cm.sum()
    return {
        "pixel_accuracy": float(tp.sum() / total) if total else float("nan"),
        "mean_class_accuracy": float(np.nanmean(class_acc)) if np.any(np.isfinite(class_acc)) else float("nan"),
        "per_class_iou": [None if not np.isfinite(v) else float(v) for v in iou],
        "mean_iou": float(np.nanmean(iou)) if np.any(np.isfinite(iou)) else float("nan"),
        "confusion_matrix": cm.astype(np.int64).tolist(),
    }


def calibration(probabilities: ArrayLike, labels: ArrayLike, bins: int = 15) -> dict[str, float]:
    """NLL of the true class and expected calibration error (top-class confidence, equal-width bins).

    Args:
        probabilities: (N, C) class probabilities.
        labels: (N,) true classes.
        bins: confidence bins for the ECE (Guo et al. 2017 use 15).

    Raises:
        ValueError: on mismatched shapes.
    """
    p = np.asarray(probabilities, dtype=np.float64)
    t = np.asarray(labels).astype(np.int64).ravel()
    if p.ndim != 2 or p.shape[0] != t.size:
        raise ValueError(f"calibration: probabilities {p.shape} do not match labels {t.shape}")
    true_p = np.clip(p[np.arange(t.size), t], 1e-12, 1.0)
    confidence = p.max(axis=1)
    correct = p.argmax(axis=1) == t
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(confidence, edges[1:-1]), 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        sel = which == b
        if sel.any():
            ece += sel.mean() * abs(correct[sel].mean() - confidence[sel].mean())
    return {"nll": float(-np.log(true_p).mean()), "ece": float(ece)}
