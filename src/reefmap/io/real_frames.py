"""Real frames with measured depth for scoring the range model (`reefmap evaluate real`).

Layout (as `../shared/realdata/flsea`): `images/` with one image a frame, `depth_m.npz` with one array
`depth_<frame>` (H, W) a frame in metres along the optical axis (0 = no data), and `frames.csv` with at least
the columns `frame, image, fx_px, fy_px, cx_px, cy_px` (the image path relative to the folder, the pinhole
intrinsics of the full image in pixels). Depth is turned into range along each pixel's ray,
r = z |((u - cx) / fx, (v - cy) / fy, 1)|, and image and range are fitted to the model's input
(`reefmap.io.model_input`). A frame that cannot be used is skipped with its reason counted; only a folder
that cannot be read at all raises.
"""

from __future__ import annotations

import csv
import io
import math
import os
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.frame_source import read_image_rgb
from reefmap.io.model_input import camera_for_model, fit_image, fit_nearest

__all__ = [
    "REQUIRED_COLUMNS",
    "RealFolderWriter",
    "RealFrame",
    "RealFrames",
    "open_real_frames",
    "range_from_depth",
]

REQUIRED_COLUMNS = ("frame", "image", "fx_px", "fy_px", "cx_px", "cy_px")
MAX_DEPTH_M = 1000.0
"""Depths above this are taken for a corrupt array, not for water."""


@dataclass(frozen=True)
class RealFrame:
    """One real frame at the model's input size.

    Attributes:
        frame: the frame's name in frames.csv.
        image: (h, w, 3) uint8 RGB, fitted to the model.
        range_m: (h, w) float32 range along the ray, metres; NaN = no data.
        camera: the fitted image's camera.
        image_full: (H, W, 3) uint8, the image as stored (twins such as a white-balanced one are made from it).
    """

    frame: str
    image: NDArray[np.uint8]
    range_m: NDArray[np.float32]
    camera: PinholeCamera
    image_full: NDArray[np.uint8]


@dataclass
class RealFrames:
    """The frames of a real-frame folder, read one at a time (`frames()`), with the skips counted.

    Attributes:
        folder: the folder.
        rows: frames.csv's rows.
        size_px: the model's (width, height).
        skipped: reason -> frames skipped for it (filled as `frames()` runs).
    """

    folder: Path
    rows: list[dict[str, str]]
    size_px: tuple[int, int]
    skipped: Counter = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.rows)

    def frames(self) -> Iterator[RealFrame]:
        """The usable frames in frames.csv's order; each unusable one adds its reason to `skipped`.

        Raises:
            ValueError: depth_m.npz missing or not an npz archive.
        """
        path = self.folder / "depth_m.npz"
        try:
            archive = np.load(path, allow_pickle=False)
        except FileNotFoundError as exc:
            raise ValueError(f"{path}: depth archive not found") from exc
        except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: not a readable npz archive ({type(exc).__name__}: {exc})") from exc
        with archive:
            for row in self.rows:
                frame, reason = self._read(row, archive)
                if frame is None:
                    self.skipped[reason] += 1
                    continue
                yield frame

    def _read(self, row: dict[str, str], archive) -> tuple[RealFrame | None, str]:
        if any(not row.get(c) for c in REQUIRED_COLUMNS):
            return None, "row incomplete"
        name = row["frame"]
        intrinsics = _intrinsics(row)
        if intrinsics is None:
            return None, "intrinsics not positive finite numbers"
        image_path = (self.folder / row["image"]).resolve()
        if not image_path.is_relative_to(self.folder.resolve()):
            return None, "image path outside the folder"
        try:
            image = read_image_rgb(image_path)
        except ValueError:
            return None, "image missing or unreadable"
        key = f"depth_{name}"
        if key not in archive.files:
            return None, "no depth array"
        try:
            depth = np.asarray(archive[key], dtype=np.float32)
        except (OSError, EOFError, ValueError, zipfile.BadZipFile):
            return None, "depth array unreadable"
        if depth.shape != image.shape[:2]:
            return None, "depth and image sizes differ"
        if not np.all(np.isfinite(depth)) or depth.min() < 0 or depth.max() > MAX_DEPTH_M:
            return None, "depth negative, non-finite or absurd"
        h, w = depth.shape
        camera_full = PinholeCamera(w, h, *intrinsics)
        range_full = range_from_depth(depth, camera_full)
        return (
            RealFrame(
                frame=name,
                image=fit_image(image, self.size_px),
                range_m=fit_nearest(range_full, self.size_px).astype(np.float32),
                camera=camera_for_model(camera_full, self.size_px),
                image_full=image,
            ),
            "",
        )


def range_from_depth(depth_m: NDArray, camera: PinholeCamera) -> NDArray[np.float32]:
    """(H, W) float32 range along each pixel's pinhole ray of a depth map along the optical axis; 0 (no data)
    becomes NaN.

    Args:
        depth_m: (H, W) depth, metres, 0 = no data.
        camera: the depth map's camera (its size must be the map's).

    Raises:
        ValueError: a depth map that is not the camera's size.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    if z.shape != (camera.height_px, camera.width_px):
        raise ValueError(f"range_from_depth: depth {z.shape} is not the camera's {camera.height_px}x{camera.width_px}")
    # a unit ray's z is 1 / |((u - cx) / fx, (v - cy) / fy, 1)|
    return np.where(z > 0, z / camera.pixel_rays[..., 2], np.nan).astype(np.float32)


def open_real_frames(folder: str | os.PathLike, size_px: tuple[int, int], frames: str | None = None) -> RealFrames:
    """The real-frame folder's frames.csv, checked; the frames are read by `RealFrames.frames()`.

    Args:
        folder: the folder.
        size_px: the model's (width, height).
        frames: only these frames: "FIRST-LAST" (names from FIRST to LAST inclusive, in the order of the
            names as text, as zero-padded numbers sort) or "A,B,C"; None: all.

    Raises:
        ValueError: folder or frames.csv missing, a required column missing, no rows, a frame name twice, or a
            selection that is malformed or names no frame.
    """
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"{root}: real-frame folder not found")
    table = root / "frames.csv"
    try:
        with open(table, newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in REQUIRED_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ValueError(f"{table}: missing columns {', '.join(missing)} (need {', '.join(REQUIRED_COLUMNS)})")
            rows = [dict(r) for r in reader]
    except FileNotFoundError as exc:
        raise ValueError(f"{table}: not found") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{table}: not a CSV table ({exc})") from exc
    if not rows:
        raise ValueError(f"{table}: no frames")
    names = Counter(r["frame"] for r in rows)
    twice = sorted(n for n, k in names.items() if k > 1)
    if twice:
        raise ValueError(f"{table}: frame {twice[0]!r} listed {names[twice[0]]} times")
    if frames is not None:
        selected = _selection(frames)
        rows = [r for r in rows if selected(r["frame"])]
        if not rows:
            raise ValueError(f"{table}: no frame in the selection {frames!r}")
    return RealFrames(root, rows, tuple(int(v) for v in size_px))


def _selection(selection: str) -> Callable[[str], bool]:
    """Whether a frame name is in "FIRST-LAST" (inclusive, names compared as text) or in "A,B,C".

    Raises:
        ValueError: a malformed selection.
    """
    parts = [p.strip() for p in selection.split(",")]
    if len(parts) == 1 and parts[0].count("-") == 1:
        first, last = (p.strip() for p in parts[0].split("-"))
        if not first or not last or first > last:
            raise ValueError(f"frames {selection!r}: expected FIRST-LAST with FIRST <= LAST, or A,B,C")
        return lambda name: first <= name <= last
    if not all(parts):
        raise ValueError(f"frames {selection!r}: an empty name in the list")
    return set(parts).__contains__


def _intrinsics(row: dict[str, str]) -> tuple[float, float, float, float] | None:
    """(fx, fy, cx, cy) of a frames.csv row, pixels; None unless all are finite numbers and fx, fy > 0."""
    try:
        fx, fy, cx, cy = (float(row[key]) for key in ("fx_px", "fy_px", "cx_px", "cy_px"))
    except (TypeError, ValueError):
        return None
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx <= 0 or fy <= 0:
        return None
    return fx, fy, cx, cy


class RealFolderWriter:
    """Writes a real-frame folder (the layout `open_real_frames` reads) a frame at a time; `close()` writes
    depth_m.npz and frames.csv, each atomically.

    Args:
        folder: the folder to write (created).

    Raises:
        OSError: a folder that cannot be written.
    """

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)
        (self.folder / "images").mkdir(parents=True, exist_ok=True)
        self._depths: dict[str, NDArray[np.float32]] = {}
        self._rows: list[list] = []

    def add(self, name: str, image: NDArray[np.uint8], depth_m: NDArray, camera: PinholeCamera) -> None:
        """One frame: its image, its depth along the optical axis (metres; NaN or 0: none) and its camera.

        Raises:
            ValueError: a name that is not a plain file stem or is taken, or sizes that differ.
        """
        if not name or Path(name).name != name or f"depth_{name}" in self._depths:
            raise ValueError(f"RealFolderWriter: frame name {name!r} is not a plain, new name")
        depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        if depth.shape != image.shape[:2] or depth.shape != (camera.height_px, camera.width_px):
            raise ValueError(f"RealFolderWriter: {name}: image {image.shape}, depth {depth.shape} and camera differ")
        from reefmap.io.dataset import write_png  # PIL: loaded by the writer only

        write_png(self.folder / "images" / f"{name}.png", image)
        self._depths[f"depth_{name}"] = np.maximum(depth, 0.0)
        valid = float(np.count_nonzero(depth > 0) / depth.size)
        self._rows.append([name, f"images/{name}.png", camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, valid])

    def close(self) -> Path:
        """Write depth_m.npz and frames.csv; returns the folder.

        Raises:
            OSError: not writable.
        """
        from reefmap.io.atomic import write_atomic

        write_atomic(self.folder / "depth_m.npz", lambda h: np.savez_compressed(h, **self._depths))
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow([*REQUIRED_COLUMNS, "valid_fraction"])
        writer.writerows(self._rows)
        write_atomic(self.folder / "frames.csv", lambda h: h.write(buffer.getvalue().encode("utf-8")))
        return self.folder
