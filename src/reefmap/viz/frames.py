"""Camera frames as the pipeline saw them: image, predicted classes, true classes, range variance."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from reefmap.io.atomic import atomic_path
from reefmap.ranging.bins import RangeBins, range_moments
from reefmap.viz.contact_sheet import overlay_labels

__all__ = ["plot_frames"]


def plot_frames(
    frames: list[tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8] | None, str]],
    path: str | os.PathLike,
    bins: RangeBins | None = None,
) -> Path:
    """Write a PNG with a row per frame: image, predicted classes over it, true classes, range variance.

    Args:
        frames: (image (H, W, 3) uint8, probabilities (C, H, W), true labels (H, W) or None, caption) each.
        path: output PNG.
        bins: range classes of the probabilities (for the variance).

    Raises:
        ValueError: no frames.
        OSError: if the file cannot be written.
    """
    if not frames:
        raise ValueError("plot_frames: no frames")
    bins = bins or RangeBins()
    # a fixed layout: the constrained one measured every label of every row, most of the figure's time
    height_in = 3.1 * len(frames)
    fig, axes = plt.subplots(len(frames), 4, figsize=(16, height_in), squeeze=False)
    fig.subplots_adjust(
        left=0.01, right=0.96, bottom=0.1 / height_in, top=1 - 0.3 / height_in, wspace=0.04, hspace=0.12
    )
    max_var = float(np.max(np.asarray(bins.class_ranges_m)) - np.min(np.asarray(bins.class_ranges_m))) ** 2 / 4
    for row, (image, probs, labels, caption) in zip(axes, frames, strict=True):
        predicted = np.argmax(probs, axis=0).astype(np.uint8)
        _, var = range_moments(probs, bins)
        row[0].imshow(image)
        row[0].set_title(caption, fontsize=9)
        row[1].imshow(overlay_labels(image, predicted, alpha=0.5))
        row[1].set_title("predicted: near red, mid green, far blue", fontsize=9)
        if labels is not None:
            row[2].imshow(overlay_labels(image, labels, alpha=0.5))
            row[2].set_title("true classes", fontsize=9)
        im = row[3].imshow(var, cmap="magma", vmin=0.0, vmax=max_var)
        row[3].set_title("range variance [m^2]", fontsize=9)
        fig.colorbar(im, ax=row[3], shrink=0.8, fraction=0.05, pad=0.02)
        for ax in row:
            ax.axis("off")
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return Path(path)
