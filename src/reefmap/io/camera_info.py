"""ROS `camera_calibration` / camera_info YAML for the pinhole camera (plumb_bob)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.atomic import write_atomic
from reefmap.io.calibration import load_calibration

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
    """Read a ROS camera_info YAML (plumb_bob or no distortion); `load_calibration` with the format fixed.

    Raises:
        ValueError: missing file, invalid YAML, another format, or missing / inconsistent fields, naming them.
    """
    return load_calibration(path, expect="ros")
