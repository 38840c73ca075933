"""Segmentation and calibration scores accumulated over frames whose labels have holes (IGNORE_LABEL)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from reefmap.ranging.measured import IGNORE_LABEL
from reefmap.ranging.metrics import calibration, confusion_matrix, segmentation_scores

__all__ = ["LabelledScores"]


class LabelledScores:
    """Pooled scores of a model's probabilities against labels, holes left out, added a batch at a time.

    Args:
        num_classes: the model's classes.
        calibration_stride: calibration uses every k-th valid pixel (neighbours are strongly correlated).

    Raises:
        ValueError: fewer than two classes or a stride below 1.
    """

    def __init__(self, num_classes: int, calibration_stride: int = 7) -> None:
        if num_classes < 2 or calibration_stride < 1:
            raise ValueError(
                f"LabelledScores: need >= 2 classes and a stride >= 1, got {num_classes}, {calibration_stride}"
            )
        self.num_classes = num_classes
        self.calibration_stride = calibration_stride
        self.confusion = np.zeros((num_classes, num_classes), dtype=np.int64)
        self.frames: list[dict] = []
        self._probabilities: list[NDArray[np.float32]] = []
        self._labels: list[NDArray[np.uint8]] = []

    def add(self, probabilities: NDArray, labels: NDArray, names: list[str]) -> list[dict]:
        """Score a batch; returns and keeps its per-frame scores.

        Args:
            probabilities: (N, C, H, W) class probabilities.
            labels: (N, H, W) uint8 true classes, IGNORE_LABEL where unmeasured.
            names: the N frames' names.

        Returns:
            per frame {"frame", "pixel_accuracy", "mean_iou", "valid_pixels"} (scores None without a valid pixel).

        Raises:
            ValueError: shapes that do not match, or a label that is neither a class nor IGNORE_LABEL.
        """
        p = np.asarray(probabilities)
        t = np.asarray(labels)
        shapes_agree = p.ndim == 4 and p.shape[1] == self.num_classes and p.shape[0:1] + p.shape[2:] == t.shape
        if not shapes_agree or len(names) != len(t):
            raise ValueError(f"LabelledScores.add: probabilities {p.shape}, labels {t.shape}, {len(names)} names")
        valid = t != IGNORE_LABEL
        if np.any(t[valid] >= self.num_classes):
            raise ValueError(f"LabelledScores.add: labels must be < {self.num_classes} or {IGNORE_LABEL}")
        predicted = p.argmax(axis=1)
        scored = []
        for k, name in enumerate(names):
            cm = confusion_matrix(t[k][valid[k]], predicted[k][valid[k]], self.num_classes)
            self.confusion += cm
            frame_scores = segmentation_scores(cm) if cm.sum() else None
            scored.append(
                {
                    "frame": name,
                    "pixel_accuracy": None if frame_scores is None else frame_scores["pixel_accuracy"],
                    "mean_iou": None if frame_scores is None else frame_scores["mean_iou"],
                    "valid_pixels": int(cm.sum()),
                }
            )
            self._probabilities.append(np.moveaxis(p[k], 0, -1)[valid[k]][:: self.calibration_stride])
            self._labels.append(t[k][valid[k]][:: self.calibration_stride])
        self.frames.extend(scored)
        return scored

    def result(self) -> dict[str, object]:
        """Pooled pixel accuracy, mean class accuracy, per-class and mean IoU, confusion matrix, NLL, ECE, and
        `frames` (the per-frame scores).

        Raises:
            ValueError: no valid pixel was added.
        """
        if not self.confusion.sum():
            raise ValueError("LabelledScores: no valid pixel to score")
        scores = segmentation_scores(self.confusion)
        scores.update(calibration(np.concatenate(self._probabilities), np.concatenate(self._labels)))
        scores["frames"] = list(self.frames)
        return scores
