"""Camera calibration files and messages -> `PinholeCamera` (docs/usage.md, "Calibration").

Formats, detected from the content:
- ROS `camera_calibration` / camera_info YAML: `image_width`, `image_height`, `camera_matrix`,
  `distortion_model`, `distortion_coefficients` (what `cameracalibrator` and `camera_info_manager` write);
- OpenCV FileStorage YAML (`%YAML:1.0` or `%YAML 1.2`, `!!opencv-matrix`): `camera_matrix` (or `K`, `cameraMatrix`),
  `distortion_coefficients` (or `D`, `dist_coeffs`, `distCoeffs`), `image_width` / `image_height` (or
  `image_size` / `imageSize` as [w, h]);
- Kalibr camchain YAML: `cam0: {camera_model: pinhole, intrinsics: [fu, fv, pu, pv], distortion_model: radtan,
  distortion_coeffs: [k1, k2, r1, r2], resolution: [w, h]}` (the camera named by `camera`, default cam0);
- sensor_msgs/CameraInfo messages (ROS 1 `K`/`D` or ROS 2 `k`/`d` fields), see `camera_from_camera_info`.

Only the pinhole model with plumb_bob / radtan distortion (k1, k2, p1, p2[, k3]) or none is supported: other
models (rational_polynomial with non-zero k4..k6, equidistant / fisheye) are an error naming the model,
never silently truncated.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from reefmap.geometry.camera import PinholeCamera

__all__ = ["camera_from_camera_info", "camera_from_ros_yaml", "load_calibration"]

_PLUMB_BOB_NAMES = ("plumb_bob", "radtan", "radial-tangential", "")


class _OpenCVLoader(yaml.SafeLoader):
    """PyYAML loader for OpenCV FileStorage: `!!opencv-matrix` / `!!opencv-nd-matrix` nodes become mappings."""


def _construct_opencv_matrix(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict:
    return loader.construct_mapping(node, deep=True)


_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", _construct_opencv_matrix)
_OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", _construct_opencv_matrix)


def _distortion(model: str, coefficients: list[float], source: str) -> tuple[float, float, float, float, float]:
    """(k1, k2, p1, p2, k3) from a model name and its coefficients."""
    coeffs = [float(c) for c in coefficients]
    name = (model or "").lower()
    if name == "rational_polynomial" and len(coeffs) == 8 and not any(coeffs[5:]):
        coeffs = coeffs[:5]  # a rational model whose denominator terms are zero is plumb_bob
    elif name not in _PLUMB_BOB_NAMES:
        raise ValueError(f"{source}: distortion model {model!r} is not supported (plumb_bob / radtan or none)")
    if not coeffs:
        coeffs = [0.0] * 5
    if len(coeffs) == 4:
        coeffs.append(0.0)
    if len(coeffs) != 5:
        raise ValueError(f"{source}: {len(coeffs)} distortion coefficients; expected 4 or 5 (k1 k2 p1 p2 [k3])")
    if not all(np.isfinite(coeffs)):
        raise ValueError(f"{source}: distortion coefficients must be finite, got {coeffs}")
    return tuple(coeffs)  # type: ignore[return-value]


def _camera(width: Any, height: Any, k: Any, distortion: tuple, source: str) -> PinholeCamera:
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise ValueError(f"{source}: the camera matrix must have 9 values, got {k.size}")
    k = k.reshape(3, 3)
    if not np.all(np.isfinite(k)) or k[2, 2] == 0:
        raise ValueError(f"{source}: the camera matrix is not finite or its last element is 0")
    k = k / k[2, 2]
    if abs(k[0, 1]) > 1e-9 * abs(k[0, 0]) or np.any(np.abs(k[1:, 0]) > 1e-12) or abs(k[2, 1]) > 1e-12:
        raise ValueError(f"{source}: the camera matrix has skew or is not upper triangular: {k.tolist()}")
    try:
        w, h = int(width), int(height)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{source}: image size {width!r} x {height!r} is not a pair of integers") from exc
    if not (0 <= k[0, 2] <= w and 0 <= k[1, 2] <= h):
        raise ValueError(f"{source}: principal point ({k[0, 2]}, {k[1, 2]}) lies outside the {w}x{h} image")
    try:
        return PinholeCamera(w, h, k[0, 0], k[1, 1], k[0, 2], k[1, 2], distortion)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from exc


def _require(data: dict, keys: tuple[str, ...], source: str) -> Any:
    for key in keys:
        if key in data:
            return data[key]
    raise ValueError(f"{source}: missing field {keys[0]!r}" + (f" (or {', '.join(keys[1:])})" if keys[1:] else ""))


def _matrix_data(value: Any, field: str, source: str) -> list:
    if isinstance(value, dict):
        if "data" not in value:
            raise ValueError(f"{source}: field {field!r} has no 'data'")
        return list(value["data"])
    if isinstance(value, list | tuple):
        return list(np.asarray(value, dtype=np.float64).reshape(-1))
    raise ValueError(f"{source}: field {field!r} is not a matrix")


def camera_from_ros_yaml(data: dict, source: str = "camera_info") -> PinholeCamera:
    """The camera of a parsed ROS camera_info YAML mapping.

    Raises:
        ValueError: missing or inconsistent fields, naming them and `source`.
    """
    width = _require(data, ("image_width",), source)
    height = _require(data, ("image_height",), source)
    k = _matrix_data(_require(data, ("camera_matrix",), source), "camera_matrix", source)
    dist = _matrix_data(data.get("distortion_coefficients", {"data": []}), "distortion_coefficients", source)
    return _camera(width, height, k, _distortion(data.get("distortion_model", "plumb_bob"), dist, source), source)


def _camera_from_opencv(data: dict, source: str) -> PinholeCamera:
    k = _matrix_data(
        _require(data, ("camera_matrix", "K", "cameraMatrix", "Camera_Matrix"), source), "camera_matrix", source
    )
    dist_value = data.get("distortion_coefficients", data.get("D", data.get("dist_coeffs", data.get("distCoeffs"))))
    dist = [] if dist_value is None else _matrix_data(dist_value, "distortion_coefficients", source)
    if "image_width" in data or "image_height" in data:
        width, height = _require(data, ("image_width",), source), _require(data, ("image_height",), source)
    else:
        size = _require(data, ("image_size", "imageSize", "image_width"), source)
        values = _matrix_data(size, "image_size", source) if not isinstance(size, list) else size
        if len(values) != 2:
            raise ValueError(f"{source}: image_size must be [width, height], got {values}")
        width, height = values
    return _camera(width, height, k, _distortion(str(data.get("distortion_model", "plumb_bob")), dist, source), source)


def _camera_from_kalibr(data: dict, camera: str, source: str) -> PinholeCamera:
    if camera not in data:
        raise ValueError(f"{source}: no camera {camera!r} in the camchain (it has {sorted(data)})")
    cam = data[camera]
    where = f"{source} [{camera}]"
    if not isinstance(cam, dict):
        raise ValueError(f"{where}: expected a mapping")
    model = _require(cam, ("camera_model",), where)
    if model != "pinhole":
        raise ValueError(f"{where}: camera_model {model!r} is not supported (pinhole)")
    intrinsics = list(_require(cam, ("intrinsics",), where))
    if len(intrinsics) != 4:
        raise ValueError(f"{where}: intrinsics must be [fu, fv, pu, pv], got {intrinsics}")
    fu, fv, pu, pv = (float(v) for v in intrinsics)
    resolution = list(_require(cam, ("resolution",), where))
    if len(resolution) != 2:
        raise ValueError(f"{where}: resolution must be [width, height], got {resolution}")
    dist = _distortion(str(cam.get("distortion_model", "radtan")), list(cam.get("distortion_coeffs", [])), where)
    return _camera(resolution[0], resolution[1], [fu, 0, pu, 0, fv, pv, 0, 0, 1], dist, where)


def camera_from_camera_info(message: Any, source: str = "CameraInfo") -> PinholeCamera:
    """The camera of a sensor_msgs/CameraInfo message (rosbags' ROS 1 `K`, `D` or ROS 2 `k`, `d` fields).

    Raises:
        ValueError: missing fields, a zero (uncalibrated) camera matrix, unsupported distortion.
    """
    k = getattr(message, "k", getattr(message, "K", None))
    d = getattr(message, "d", getattr(message, "D", None))
    if k is None or not hasattr(message, "width"):
        raise ValueError(f"{source}: not a CameraInfo message (no K / width)")
    if not np.any(np.asarray(k)):
        raise ValueError(f"{source}: the camera matrix K is all zeros (an uncalibrated camera)")
    dist = _distortion(str(message.distortion_model), [] if d is None else list(np.asarray(d)), source)
    return _camera(message.width, message.height, k, dist, source)


def load_calibration(path: str | os.PathLike, camera: str = "cam0", expect: str | None = None) -> PinholeCamera:
    """Read a ROS camera_info, OpenCV FileStorage or Kalibr camchain YAML file.

    Args:
        path: the file.
        camera: which camera of a Kalibr camchain.
        expect: "ros" to accept only a ROS camera_info file (a dataset's camera_info.yaml); None: any format.

    Raises:
        ValueError: missing or unreadable file, unknown format, missing or inconsistent fields (named).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the calibration ({exc.strerror or exc})") from exc
    opencv = text.lstrip().startswith("%YAML:") or "!!opencv-matrix" in text
    lines = text.splitlines()
    if lines and lines[0].startswith("%YAML"):
        # OpenCV 4 writes `%YAML:1.0`, which PyYAML cannot parse, OpenCV 5 `%YAML 1.2`; the content is plain YAML.
        text = "\n".join(lines[1:])
    try:
        data = yaml.load(text, Loader=_OpenCVLoader)
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: invalid YAML ({str(exc).splitlines()[0]})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of calibration fields")
    source = str(p)
    if expect == "ros" or (("camera_matrix" in data or "image_width" in data) and not opencv):
        return camera_from_ros_yaml(data, source)
    if opencv or any(k in data for k in ("K", "cameraMatrix", "Camera_Matrix", "camera_matrix")):
        return _camera_from_opencv(data, source)
    if any(isinstance(v, dict) and "intrinsics" in v for v in data.values()):
        return _camera_from_kalibr(data, camera, source)
    raise ValueError(
        f"{p}: unknown calibration format (expected ROS camera_info, OpenCV FileStorage or Kalibr camchain YAML)"
    )
