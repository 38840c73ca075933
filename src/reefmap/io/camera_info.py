"""ROS `camera_calibration` / camera_info YAML for the pinhole camera (plumb_bob)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from reefmap.geometry.camera import PinholeCamera
from reefmap.io.atomic import write_atomic
from reefmap.io.calibration import camera_from_ros_yaml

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
    return camera_from_ros_yaml(data, str(p))
