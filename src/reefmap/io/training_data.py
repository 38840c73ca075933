"""Loading training splits from simulator dataset folders (frames.csv names each frame's terrain seed)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from reefmap.io.dataset import read_png, read_range_npz
from reefmap.ranging.train import SplitArrays, log_range_target, split_of_terrain

__all__ = ["load_split"]


def load_split(
    dataset_dirs: list[str | os.PathLike],
    split: str,
    validation_share: float = 0.1,
    test_share: float = 0.1,
    *,
    ranges: bool = False,
) -> SplitArrays:
    """All frames of the datasets whose terrain falls in `split` ('train', 'val', 'test' or 'all'); with
    `ranges`, also each frame's log-range target from ranges/NNNNNN.npz (`log_range_target`).

    Raises:
        ValueError: a folder without frames.csv, unreadable images or range files, or no frame in the split.
    """
    images, labels, terrains, log_ranges = [], [], [], []
    for root in map(Path, dataset_dirs):
        frames = root / "frames.csv"
        if not frames.exists():
            raise ValueError(
                f"{root}: not a training dataset (no frames.csv); make one with `reefmap simulate dataset`"
            )
        with open(frames, newline="") as handle:
            rows = list(csv.DictReader(handle))
        for row in rows:
            seed = int(row["terrain_seed"])
            if split != "all" and split_of_terrain(seed, validation_share, test_share) != split:
                continue
            name = f"{int(row['index']):06d}.png"
            images.append(read_png(root / "images" / name))
            labels.append(read_png(root / "labels" / name))
            terrains.append(seed)
            if ranges:
                log_ranges.append(_log_range(root / "ranges" / name.replace(".png", ".npz"), labels[-1].shape))
    if not images:
        raise ValueError(f"no {split} frames in {', '.join(map(str, dataset_dirs))}")
    return SplitArrays(np.stack(images), np.stack(labels), terrains, np.stack(log_ranges) if ranges else None)


def _log_range(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    range_m = read_range_npz(path)
    if range_m.shape != shape:
        raise ValueError(f"{path}: range image of shape {range_m.shape}, its label image is {shape}")
    try:
        return log_range_target(range_m)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc
