"""The camera-tilt input of a range network (`ERFNetConfig.tilt_input`), importable without PyTorch.

A vehicle knows which way is down in its camera's frame: roll and pitch from its IMU (or the pose
estimate's rotation) and the camera mounting. With the pinhole intrinsics that gives every pixel the sine of
its ray's angle below the horizontal, s = (d . r) / |r| with d the unit down vector in the sensor frame and
r = ((u - cx) / fx, (v - cy) / fy, 1) the pixel's ray (distortion ignored: the input is a cue, not a
measurement). Over a flat floor at altitude A the range along that ray is A / s: the pixel's place in the
frame only says where a surface lies once the camera's tilt is known, and with the tilt given the network
need not guess it from the image (the training frames tilt the camera by 10-30 deg).

Sensor frame: x right, y down, z forward (docs/conventions.md); map frame z up.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.geometry.transform import Transform

__all__ = ["check_down_sensor", "down_for_camera_pitch", "down_in_sensor", "ray_depression_sines"]

_MIN_NORM = 1e-6


def down_in_sensor(map_from_sensor: Transform) -> NDArray[np.float64]:
    """The unit down direction (3,) in the sensor frame of a camera posed `map_from_sensor` (map z up)."""
    return map_from_sensor.rotation.T @ np.array([0.0, 0.0, -1.0])


def down_for_camera_pitch(pitch_down_deg: ArrayLike) -> NDArray[np.float64]:
    """Down directions (..., 3) in the sensor frame of level cameras pitched down by `pitch_down_deg` (...),
    degrees, without roll: (0, cos a, sin a) (the training frames of `reefmap simulate dataset`)."""
    a = np.radians(np.asarray(pitch_down_deg, dtype=np.float64))
    return np.stack([np.zeros_like(a), np.cos(a), np.sin(a)], axis=-1)


def check_down_sensor(down_sensor: ArrayLike, count: int, name: str = "down_sensor") -> NDArray[np.float32]:
    """`down_sensor` (3,) or (count, 3) as (count, 3) float32 unit vectors (one (3,) vector serves every image).

    Raises:
        ValueError: naming `name`: the wrong shape, non-finite values or a (near) zero vector.
    """
    d = np.asarray(down_sensor, dtype=np.float64)
    if d.shape == (3,):
        d = np.broadcast_to(d, (count, 3))
    if d.shape != (count, 3):
        raise ValueError(f"{name}: expected (3,) or ({count}, 3) down directions, got shape {d.shape}")
    if not np.isfinite(d).all():
        raise ValueError(f"{name}: non-finite values")
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    if (norm < _MIN_NORM).any():
        raise ValueError(f"{name}: a zero vector has no direction")
    return (d / norm).astype(np.float32)


def ray_depression_sines(
    down_sensor: ArrayLike,
    intrinsics_px: tuple[float, float, float, float],
    rows_px: ArrayLike,
    cols_px: ArrayLike,
) -> NDArray[np.float64]:
    """Sine of the angle below the horizontal of the rays of pixels (rows x cols) for each down direction.

    The reference the network's in-graph channel is tested against (`RangeNet`, `tilt_input`).

    Args:
        down_sensor: (N, 3) unit down directions, sensor frame.
        intrinsics_px: (fx, fy, cx, cy), pixels.
        rows_px, cols_px: (h,) and (w,) pixel coordinates v and u (OpenCV: the top-left pixel's centre is 0).

    Returns:
        (N, h, w) sines in [-1, 1] (positive below the horizon).

    Raises:
        ValueError: non-positive focal lengths.
    """
    fx, fy, cx, cy = (float(v) for v in intrinsics_px)
    if not (fx > 0 and fy > 0 and math.isfinite(fx) and math.isfinite(fy)):
        raise ValueError(f"intrinsics_px: focal lengths must be positive, got fx={fx}, fy={fy}")
    d = np.asarray(down_sensor, dtype=np.float64)
    x = (np.asarray(cols_px, dtype=np.float64) - cx) / fx
    y = (np.asarray(rows_px, dtype=np.float64) - cy) / fy
    ray_x, ray_y = np.meshgrid(x, y)  # (h, w)
    norm = np.sqrt(ray_x**2 + ray_y**2 + 1.0)
    dot = d[:, 0, None, None] * ray_x + d[:, 1, None, None] * ray_y + d[:, 2, None, None]
    return dot / norm
