"""The dataset folder (docs/dataset.md): written by `reefmap simulate`, read by training and mapping.

DIR/metadata.json       format, scenario / generator, seed, frame count, image size, range bins,
                        base_from_sensor (4x4), water type, reefmap version
DIR/config.yaml         the resolved simulator config
DIR/camera_info.yaml    ROS camera_info of the camera
DIR/poses.csv           frame, stamp_ns, true pose, estimated pose (x y z qx qy qz qw), 36 covariance values
DIR/images/NNNNNN.png   8-bit sRGB
DIR/labels/NNNNNN.png   8-bit range class per pixel (0 near, 1 mid, 2 far, 3 free)
DIR/ranges/NNNNNN.npz   float32 `range_m`, metres along the ray, inf where no surface
DIR/right/NNNNNN.png    right stereo image (when simulated with --stereo)
DIR/truth.npz           heights_m (nx, ny), resolution_m, origin_m, seen (nx, ny) bool
"""

from __future__ import annotations

import csv
import io
import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.io.atomic import remove_stale_temporaries, write_atomic, write_json
from reefmap.io.camera_info import read_camera_info_yaml, write_camera_info_yaml
from reefmap.io.image_file import decode_image_file

__all__ = [
    "DATASET_FORMAT",
    "DatasetReader",
    "DatasetWriter",
    "PoseRecord",
    "read_png",
    "read_range_npz",
    "write_frame_files",
    "write_png",
]

DATASET_FORMAT = "reefmap.dataset.v1"
_POSE_COLUMNS = (
    ["frame", "stamp_ns"]
    + [f"true_{k}" for k in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    + [f"est_{k}" for k in ("x", "y", "z", "qx", "qy", "qz", "qw")]
    + [f"cov_{i}{j}" for i in range(6) for j in range(6)]
)


def png_bytes(array: NDArray[np.uint8]) -> bytes:
    """An (H, W) or (H, W, 3) uint8 array encoded as PNG (the dataset's compression level).

    Raises:
        ValueError: wrong dtype or shape.
    """
    a = np.asarray(array)
    if a.dtype != np.uint8 or a.ndim not in (2, 3):
        raise ValueError(f"write_png: expected uint8 (H, W[, 3]), got {a.dtype} {a.shape}")
    buffer = io.BytesIO()
    Image.fromarray(a).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def write_png(path: str | os.PathLike, array: NDArray[np.uint8]) -> Path:
    """Write an (H, W) or (H, W, 3) uint8 array as PNG, atomically.

    Raises:
        ValueError: wrong dtype or shape. OSError: not writable.
    """
    data = png_bytes(array)
    return write_atomic(path, lambda h: h.write(data))


def read_png(path: str | os.PathLike) -> NDArray[np.uint8]:
    """Read a PNG into a uint8 array.

    Raises:
        ValueError: missing or corrupt file, naming it.
    """
    return decode_image_file(path, str(path), rgb=False)


def read_range_npz(path: str | os.PathLike) -> NDArray[np.float32]:
    """(H, W) float32 range image of a dataset frame (`range_m` in ranges/NNNNNN.npz), metres, inf = no surface.

    Raises:
        ValueError: missing, truncated or corrupt file, or no `range_m` in it, naming the file.
    """
    try:
        with np.load(path) as data:
            return data["range_m"]
    except FileNotFoundError as exc:
        raise ValueError(f"{path}: range image not found") from exc
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: corrupt range image ({type(exc).__name__}: {exc})") from exc


@dataclass(frozen=True)
class PoseRecord:
    """A frame's stamp, true pose and estimated pose with covariance."""

    frame: int
    stamp_ns: int
    map_from_base: Transform
    estimate: PoseWithCovariance


def _pose_row(frame: int, stamp_ns: int, true: Transform, est: PoseWithCovariance) -> list:
    return (
        [frame, stamp_ns]
        + [*true.translation_m.tolist(), *true.quaternion_xyzw.tolist()]
        + [*est.transform.translation_m.tolist(), *est.transform.quaternion_xyzw.tolist()]
        + est.covariance.ravel().tolist()
    )


def encode_frame_files(index: int, image, labels, range_m, right_image=None) -> list[tuple[str, bytes]]:
    """One frame's files of a dataset folder, encoded: (path relative to the folder, bytes) in the order they are
    written, the image last (its presence marks the frame as done, what `DatasetWriter.has_frame` checks).

    Raises:
        ValueError: wrong image dtypes or shapes.
    """
    name = f"{index:06d}"
    files = [] if right_image is None else [(f"right/{name}.png", png_bytes(right_image))]
    files.append((f"labels/{name}.png", png_bytes(labels)))
    ranges = io.BytesIO()
    np.savez_compressed(ranges, range_m=np.asarray(range_m, dtype=np.float32))
    files.append((f"ranges/{name}.npz", ranges.getvalue()))
    files.append((f"images/{name}.png", png_bytes(image)))
    return files


def write_encoded_files(root: str | os.PathLike, files: list[tuple[str, bytes]]) -> None:
    """Write `encode_frame_files`' files under `root`, each atomically, in their order.

    Raises:
        OSError: not writable.
    """
    root = Path(root)
    for relative, data in files:
        write_atomic(root / relative, lambda h, data=data: h.write(data))


def write_frame_files(root: str | os.PathLike, index: int, image, labels, range_m, right_image=None) -> None:
    """Write one frame of a dataset folder (`encode_frame_files`, then `write_encoded_files`).

    Raises:
        ValueError: wrong image dtypes or shapes. OSError: not writable.
    """
    write_encoded_files(root, encode_frame_files(index, image, labels, range_m, right_image))


class DatasetWriter:
    """Writes a dataset folder frame by frame; finished frames survive an interruption (resumable).

    Args:
        root: the folder.
        camera: the camera (written as camera_info.yaml).
        metadata: JSON-serialisable description (scenario, seed, bins, base_from_sensor, ...).

    Raises:
        OSError: if the folder cannot be created.
    """

    def __init__(self, root: str | os.PathLike, camera: PinholeCamera, metadata: dict[str, Any]) -> None:
        self.root = Path(root)
        # a resumed folder: what a killed writer left half-written goes
        remove_stale_temporaries(self.root)
        try:
            for sub in ("images", "labels", "ranges"):
                (self.root / sub).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OSError(f"{self.root}: cannot create the dataset folder ({exc.strerror or exc})") from exc
        self.metadata = {"format": DATASET_FORMAT, **metadata}
        write_camera_info_yaml(camera, self.root / "camera_info.yaml", name="reefmap_sim")
        self._poses: dict[int, list] = {}

    def has_frame(self, index: int) -> bool:
        """True if all files of the frame exist (it was finished by an earlier run)."""
        name = f"{index:06d}"
        return all(
            (self.root / sub / f"{name}{ext}").exists()
            for sub, ext in (("images", ".png"), ("labels", ".png"), ("ranges", ".npz"))
        )

    def write_frame(self, index: int, image, labels, range_m, right_image=None) -> None:
        """Write one frame's image, labels, range (and right image)."""
        write_frame_files(self.root, index, image, labels, range_m, right_image)

    def add_pose(self, index: int, stamp_ns: int, map_from_base: Transform, estimate: PoseWithCovariance) -> None:
        """Record a frame's poses (written by `finish`)."""
        self._poses[index] = _pose_row(index, stamp_ns, map_from_base, estimate)

    def finish(self, frames: int, truth: dict[str, Any] | None = None) -> None:
        """Write poses.csv, truth.npz and metadata.json (last, so a complete metadata means a complete set)."""
        if self._poses:
            buffer = io.StringIO()
            writer = csv.writer(buffer)
            writer.writerow(_POSE_COLUMNS)
            for index in sorted(self._poses):
                writer.writerow(self._poses[index])
            write_atomic(self.root / "poses.csv", lambda h: h.write(buffer.getvalue().encode()))
        if truth is not None:
            write_atomic(self.root / "truth.npz", lambda h: np.savez_compressed(h, **truth))
        meta = {**self.metadata, "frames": frames}
        write_json(self.root / "metadata.json", meta)


class DatasetReader:
    """Reads a dataset folder.

    Raises:
        ValueError: missing folder or metadata, a foreign format, or missing files, naming them.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        meta_path = self.root / "metadata.json"
        try:
            self.metadata = json.loads(meta_path.read_text())
        except FileNotFoundError as exc:
            raise ValueError(f"{self.root}: not a dataset folder (no metadata.json)") from exc
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{meta_path}: unreadable metadata ({exc})") from exc
        if not isinstance(self.metadata, dict):
            raise ValueError(f"{meta_path}: expected a JSON object, got {type(self.metadata).__name__}")
        if self.metadata.get("format") != DATASET_FORMAT:
            raise ValueError(f"{meta_path}: format {self.metadata.get('format')!r} is not {DATASET_FORMAT}")
        frames = self.metadata.get("frames")
        if isinstance(frames, bool) or not isinstance(frames, int) or frames < 0:
            raise ValueError(f"{meta_path}: 'frames' must be a count of frames, got {frames!r}")
        self.frames = frames
        self._meta_path = meta_path

    def __len__(self) -> int:
        return self.frames

    def camera(self) -> PinholeCamera:
        """The camera from camera_info.yaml."""
        return read_camera_info_yaml(self.root / "camera_info.yaml")

    def base_from_sensor(self) -> Transform:
        """The camera mounting from the metadata.

        Raises:
            ValueError: naming metadata.json, where it holds no 4x4 rigid transform `base_from_sensor`.
        """
        if "base_from_sensor" not in self.metadata:
            raise ValueError(f"{self._meta_path}: no 'base_from_sensor' (the camera mounting)")
        try:
            return Transform.from_matrix(np.asarray(self.metadata["base_from_sensor"], dtype=np.float64))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{self._meta_path}: bad 'base_from_sensor' ({exc})") from exc

    def image(self, index: int) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 image of a frame."""
        return read_png(self.root / "images" / f"{index:06d}.png")

    def right_image(self, index: int) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 right stereo image of a frame."""
        return read_png(self.root / "right" / f"{index:06d}.png")

    def labels(self, index: int) -> NDArray[np.uint8]:
        """(H, W) uint8 range classes of a frame."""
        return read_png(self.root / "labels" / f"{index:06d}.png")

    def range_m(self, index: int) -> NDArray[np.float32]:
        """(H, W) float32 true range of a frame, metres (inf = no surface)."""
        return read_range_npz(self.root / "ranges" / f"{index:06d}.npz")

    def poses(self) -> list[PoseRecord]:
        """All pose records in frame order.

        Raises:
            ValueError: missing or malformed poses.csv.
        """
        path = self.root / "poses.csv"
        try:
            rows = list(csv.DictReader(path.read_text().splitlines()))
        except FileNotFoundError as exc:
            raise ValueError(f"{path}: not found") from exc
        out = []
        for line, row in enumerate(rows, start=2):
            try:
                true = Transform.from_quaternion(
                    [float(row[f"true_q{k}"]) for k in "xyzw"], [float(row[f"true_{k}"]) for k in "xyz"]
                )
                est = Transform.from_quaternion(
                    [float(row[f"est_q{k}"]) for k in "xyzw"], [float(row[f"est_{k}"]) for k in "xyz"]
                )
                cov = np.array([float(row[f"cov_{i}{j}"]) for i in range(6) for j in range(6)]).reshape(6, 6)
                out.append(PoseRecord(int(row["frame"]), int(row["stamp_ns"]), true, PoseWithCovariance(est, cov)))
            except (KeyError, ValueError, TypeError) as exc:
                raise ValueError(f"{path}:{line}: bad pose row ({exc})") from exc
        return out

    def truth(self) -> dict[str, NDArray]:
        """heights_m, resolution_m, origin_m, seen from truth.npz.

        Raises:
            ValueError: naming truth.npz, where it is missing, unreadable, holds pickled objects or lacks the
                heights, their resolution or their origin.
        """
        path = self.root / "truth.npz"
        try:
            with np.load(path, allow_pickle=False) as data:
                truth = {k: data[k] for k in data.files}
        except FileNotFoundError as exc:
            raise ValueError(f"{path}: not found") from exc
        except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: unreadable truth ({type(exc).__name__}: {exc})") from exc
        missing = [k for k in ("heights_m", "resolution_m", "origin_m") if k not in truth]
        if missing:
            raise ValueError(f"{path}: no {', '.join(missing)}")
        return truth
