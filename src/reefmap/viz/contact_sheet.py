"""A contact sheet of dataset images with their range-class labels overlaid."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from reefmap.io.dataset import read_png, write_png

__all__ = ["CLASS_COLOURS", "overlay_labels", "write_contact_sheet"]

# near red, mid green, far blue, free: none (as the founding paper's figures)
CLASS_COLOURS = np.array([[230, 40, 40], [40, 200, 60], [50, 90, 230], [0, 0, 0]], dtype=np.float32)
HOLE_GREY = np.array([128, 128, 128], dtype=np.float32)


def overlay_labels(image: np.ndarray, labels: np.ndarray, alpha: float = 0.35) -> np.ndarray:
    """(H, W, 3) uint8: the image with class colours blended over the non-free pixels, and labels past the
    classes (IGNORE_LABEL: unmeasured) painted mid grey."""
    colour = CLASS_COLOURS[np.minimum(labels, 3)]
    weight = np.where(labels[..., None] < 3, alpha, 0.0)
    blended = image * (1 - weight) + colour * weight
    return np.where(labels[..., None] > 3, HOLE_GREY, blended).astype(np.uint8)


def write_contact_sheet(dataset_dir: str | os.PathLike, path: str | os.PathLike, count: int = 16) -> Path:
    """Tile the first `count` frames (image | overlay) into one PNG.

    Raises:
        ValueError: missing frames. OSError: not writable.
    """
    root = Path(dataset_dir)
    tiles = []
    for index in range(count):
        image = read_png(root / "images" / f"{index:06d}.png")
        labels = read_png(root / "labels" / f"{index:06d}.png")
        tiles.append(np.concatenate([image, overlay_labels(image, labels)], axis=1))
    columns = 2
    rows = math.ceil(len(tiles) / columns)
    h, w, _ = tiles[0].shape
    sheet = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return write_png(path, sheet)
