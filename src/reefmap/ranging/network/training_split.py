"""Training data's plain parts, importable without PyTorch (the dataset loader and evaluation use them): the
split of terrains into train / validation / test, the log-range regression target, and the arrays of a split."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

__all__ = ["RANGE_TARGET_MAX_M", "RANGE_TARGET_MIN_M", "SplitArrays", "log_range_target", "split_of_terrain"]


def split_of_terrain(terrain_seed: int, validation_share: float = 0.1, test_share: float = 0.1) -> str:
    """'train', 'val' or 'test' for a terrain, from a hash of its seed (stable across runs and tools)."""
    h = int.from_bytes(hashlib.sha256(str(int(terrain_seed)).encode()).digest()[:8], "little") / 2**64
    if h < test_share:
        return "test"
    if h < test_share + validation_share:
        return "val"
    return "train"


# Ranges beyond this are all "free" to the classes; the regression target stops here instead of at infinity.
RANGE_TARGET_MAX_M = 6.0
RANGE_TARGET_MIN_M = 0.1


def log_range_target(range_m: np.ndarray) -> np.ndarray:
    """Regression target log(range) of range images (..., H, W) metres (inf: no surface), clipped to
    [RANGE_TARGET_MIN_M, RANGE_TARGET_MAX_M], as float16.

    Raises:
        ValueError: NaN ranges.
    """
    if np.isnan(range_m).any():
        raise ValueError("log_range_target: NaN in the range image")
    return np.log(np.clip(range_m, RANGE_TARGET_MIN_M, RANGE_TARGET_MAX_M)).astype(np.float16)


@dataclass
class SplitArrays:
    """Images (N, H, W, 3) uint8, labels (N, H, W) uint8, the terrain seed of each frame and, where loaded,
    log-range targets (N, H, W) float16 (`log_range_target`)."""

    images: np.ndarray
    labels: np.ndarray
    terrain_seeds: list[int]
    log_ranges: np.ndarray | None = None
