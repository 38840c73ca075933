"""Loading training splits from simulator dataset folders (frames.csv names each frame's terrain seed)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from reefmap.io.dataset import read_png
from reefmap.ranging.train import SplitArrays, split_of_terrain

__all__ = ["load_split"]


def load_split(
    dataset_dirs: list[str | os.PathLike], split: str, validation_share: float = 0.1, test_share: float = 0.1
) -> SplitArrays:
    """All frames of the datasets whose terrain falls in `split` ('train', 'val', 'test' or 'all').

    Raises:
        ValueError: a folder without frames.csv, unreadable images, or no frame in the split.
    """
    images, labels, terrains = [], [], []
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
    if not images:
        raise ValueError(f"no {split} frames in {', '.join(map(str, dataset_dirs))}")
    return SplitArrays(np.stack(images), np.stack(labels), terrains)
