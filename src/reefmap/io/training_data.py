"""Loading training splits from simulator dataset folders (frames.csv names each frame's terrain seed), and
all frames of a scenario folder (`reefmap simulate scenario`: one terrain, no frames.csv) for evaluation."""

from __future__ import annotations

import csv
import logging
import os
from pathlib import Path

import numpy as np

from reefmap.io.camera_info import read_camera_info_yaml
from reefmap.io.dataset import DatasetReader, read_png, read_range_npz
from reefmap.io.real_frames import open_real_frames
from reefmap.ranging.bins import RangeBins
from reefmap.ranging.measured import labels_with_holes
from reefmap.ranging.network.training_split import SplitArrays, log_range_target, split_of_terrain

__all__ = ["camera_envelope_of", "is_real_folder", "load_real_split", "load_split", "split_fov_deg"]

logger = logging.getLogger(__name__)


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

    A scenario folder (metadata.json, no frames.csv) is one terrain with no split of its own: it serves
    `split='all'` only, its frames carrying terrain seed -1.

    Raises:
        ValueError: a folder that is neither a training dataset nor a scenario, a scenario asked for a split
            other than 'all', unreadable images or range files, or no frame in the split.
    """
    chosen = []
    for root in map(Path, dataset_dirs):
        for seed, name in _frames(root, split):
            if split == "all" or split_of_terrain(seed, validation_share, test_share) == split:
                chosen.append((root, seed, name))
    if not chosen:
        raise ValueError(f"no {split} frames in {', '.join(map(str, dataset_dirs))}")
    # Filled in place rather than stacked from lists: stacking held every array twice at its peak (the
    # 8,000 frames of the both-hazes recipe with their log ranges: 25 GB, more than this 24 GB machine has).
    images = labels = log_ranges = None
    for k, (root, _, name) in enumerate(chosen):
        image = read_png(root / "images" / name)
        label = read_png(root / "labels" / name)
        if images is None:
            images = np.empty((len(chosen), *image.shape), dtype=image.dtype)
            labels = np.empty((len(chosen), *label.shape), dtype=label.dtype)
            if ranges:
                log_ranges = np.empty((len(chosen), *label.shape), dtype=np.float16)
        for folder, stack, frame in (("images", images, image), ("labels", labels, label)):
            if frame.shape != stack.shape[1:]:
                raise ValueError(f"{root / folder / name}: shape {frame.shape}, the first frame's is {stack.shape[1:]}")
            stack[k] = frame
        if ranges:
            log_ranges[k] = _log_range(root / "ranges" / name.replace(".png", ".npz"), label.shape)
    return SplitArrays(images, labels, [seed for _, seed, _ in chosen], log_ranges)


def _frames(root: Path, split: str) -> list[tuple[int, str]]:
    """(terrain seed, image file name) of every frame of a training dataset or scenario folder."""
    frames = root / "frames.csv"
    if frames.exists():
        with open(frames, newline="") as handle:
            rows = list(csv.DictReader(handle))
        try:
            return [(int(row["terrain_seed"]), f"{int(row['index']):06d}.png") for row in rows]
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{frames}: bad frame row ({exc})") from exc
    if not (root / "metadata.json").exists():
        raise ValueError(f"{root}: not a training dataset (no frames.csv); make one with `reefmap simulate dataset`")
    if split != "all":
        raise ValueError(f"{root}: a scenario folder (one terrain, no frames.csv) has no {split!r} split; use 'all'")
    return [(-1, f"{index:06d}.png") for index in range(len(DatasetReader(root)))]


def _log_range(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    range_m = read_range_npz(path)
    if range_m.shape != shape:
        raise ValueError(f"{path}: range image of shape {range_m.shape}, its label image is {shape}")
    try:
        return log_range_target(range_m)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def split_fov_deg(dataset_dir: str | os.PathLike, split: str, *, unknown_lens: bool = False) -> np.ndarray:
    """(N,) the horizontal field of view (deg) of each frame `load_split([dataset_dir], split)` loads, in its
    order: the frame's own where frames.csv gives one, else the folder's camera's (a scenario folder's frames:
    its camera's, split 'all' only).

    Args:
        dataset_dir: a training dataset or scenario folder.
        split: 'train', 'val', 'test' or 'all'.
        unknown_lens: a folder without camera_info.yaml gives NaN (lens unknown) for the frames without their
            own field of view instead of an error.

    Raises:
        ValueError: neither a training dataset nor a scenario, no camera_info.yaml (unless `unknown_lens`), a
            scenario asked for a split other than 'all', or a field of view that is not a number.
    """
    root = Path(dataset_dir)
    info = root / "camera_info.yaml"
    if not (info.is_file() or unknown_lens):
        raise ValueError(f"{root}: not a training dataset or scenario (no camera_info.yaml)")
    folder_fov = read_camera_info_yaml(info).horizontal_fov_deg if info.is_file() else float("nan")
    if not (root / "frames.csv").is_file():
        return np.full(len(_frames(root, split)), folder_fov)  # a scenario: _frames' errors name the folder
    try:
        return np.array(
            [
                _fov_deg(row, folder_fov)
                for row in _rows(root)
                if split == "all" or split_of_terrain(int(row["terrain_seed"])) == split
            ],
            dtype=np.float64,
        )
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{root / 'frames.csv'}: bad frame row ({exc})") from exc


def _rows(root: Path) -> list[dict[str, str]]:
    """frames.csv's rows."""
    with open(root / "frames.csv", newline="") as handle:
        return list(csv.DictReader(handle))


def _fov_deg(row: dict[str, str], folder_fov: float) -> float:
    """A frame's own horizontal field of view where its row gives one, else its folder's camera's.

    Raises:
        ValueError: a field of view that is not an angle in (0, 180) degrees (NaN included).
    """
    fov = row.get("horizontal_fov_deg")
    if not fov:
        return folder_fov
    value = float(fov)
    if not 0.0 < value < 180.0:
        raise ValueError(f"horizontal_fov_deg {fov!r} is not an angle in (0, 180) degrees")
    return value


def camera_envelope_of(dataset_dirs: list[str | os.PathLike]) -> dict | None:
    """The camera poses and lenses the frames of simulator training sets were rendered with: the least and
    greatest altitude (m), downward pitch (deg) and horizontal field of view (deg) over every frame in their
    frames.csv (a frame without its own field of view has its folder's camera's), rounded to 0.01; None where no
    folder is a training set (scenario and real-frame folders have no such record).

    Raises:
        ValueError: a frames.csv row without the altitude or pitch, or with values that are not numbers.
    """
    columns: dict[str, list[float]] = {"altitude_m": [], "camera_pitch_down_deg": [], "horizontal_fov_deg": []}
    for root in map(Path, dataset_dirs):
        frames, info = root / "frames.csv", root / "camera_info.yaml"
        if not (frames.is_file() and info.is_file()) or is_real_folder(root):
            continue
        rows, folder_fov = _rows(root), read_camera_info_yaml(info).horizontal_fov_deg
        try:
            for row in rows:
                columns["altitude_m"].append(float(row["altitude_m"]))
                columns["camera_pitch_down_deg"].append(float(row["pitch_down_deg"]))
                columns["horizontal_fov_deg"].append(_fov_deg(row, folder_fov))
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{frames}: bad frame row ({exc})") from exc
    if not columns["altitude_m"]:
        return None
    return {name: [round(min(v), 2), round(max(v), 2)] for name, v in columns.items()}


def is_real_folder(folder: str | os.PathLike) -> bool:
    """Whether `folder` is in the real-frame layout (`reefmap.io.real_frames`: depth_m.npz beside frames.csv)."""
    root = Path(folder)
    return (root / "depth_m.npz").is_file() and (root / "frames.csv").is_file()


def load_real_split(
    folders: list[str | os.PathLike], size_px: tuple[int, int], frames: str | None = None, bins: RangeBins | None = None
) -> SplitArrays:
    """The frames of real-frame folders as training arrays: images fitted to the model's (width, height),
    labels from the measured ranges with IGNORE_LABEL at the holes (`labels_with_holes`); terrain seed -1
    (real frames have none), no log-range targets.

    Args:
        folders: real-frame folders.
        size_px: the model's input size.
        frames: the frames of each folder to use (`open_real_frames`'s selection), None: all.
        bins: the range classes.

    Raises:
        ValueError: an unreadable folder, a selection that names no frame, or no usable frame.
    """
    images, labels = [], []
    for folder in folders:
        source = open_real_frames(folder, size_px, frames)
        for frame in source.frames():
            images.append(frame.image)
            labels.append(labels_with_holes(frame.range_m, bins))
        if source.skipped:
            logger.warning("%s: skipped %s", folder, dict(source.skipped))
    if not images:
        raise ValueError(f"no usable real frames in {', '.join(map(str, folders))}")
    return SplitArrays(np.stack(images), np.stack(labels), [-1] * len(images))
