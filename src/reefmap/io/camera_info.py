"""ROS `camera_calibration` / camera_info YAML for the pinhole camera (plumb_bob)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.atomic import write_atomic

__all__ = ["read_camera_info_yaml", "write_camera_info_yaml"]


def write_camera_info_yaml(camera: PinholeCamera, path: str | os.PathLike, name: str = "camera") -> Path:
    """Write the camera as ROS camera_info YAML (the format of `camera_calibration`).

    Raises:
        OSError: if the file cannot be written.
    """
    k = camera.intrinsic_matrix
    p = np.hstack([k, np.zeros((3, 1))])
    data = {
        "image_width": camera.width_px,
        "image_height": camera.height_px,
        "camera_name": name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": k.ravel().tolist()},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": list(camera.distortion)},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": np.eye(3).ravel().tolist()},
        "projection_matrix": {"rows": 3, "cols": 4, "data": p.ravel().tolist()},
    }
    text = yaml.safe_dump(data, sort_keys=False)
    return write_atomic(path, lambda h: h.write(text.encode()))


def read_camera_info_yaml(path: str | os.PathLike) -> PinholeCamera:
    """Read a ROS camera_info YAML (plumb_bob or no distortion).

    Raises:
        ValueError: missing file, invalid YAML, or missing / inconsistent fields, naming the field.
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ValueError(f"{p}: cannot read camera info ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: invalid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of camera_info fields")
    for key in ("image_width", "image_height", "camera_matrix"):
        if key not in data:
            raise ValueError(f"{p}: missing field {key!r}")
    k = np.asarray(data["camera_matrix"].get("data", []), dtype=np.float64)
    if k.size != 9:
        raise ValueError(f"{p}: camera_matrix.data must have 9 values, got {k.size}")
    model = data.get("distortion_model", "plumb_bob")
    dist = list(data.get("distortion_coefficients", {}).get("data", [0.0] * 5))
    if model not in ("plumb_bob", "rational_polynomial") or len(dist) < 5:
        raise ValueError(f"{p}: distortion_model {model!r} with {len(dist)} coefficients is not plumb_bob (5)")
    k = k.reshape(3, 3)
    return PinholeCamera(
        int(data["image_width"]), int(data["image_height"]), k[0, 0], k[1, 1], k[0, 2], k[1, 2], tuple(dist[:5])
    )
