"""Height measurements and their variance from sensor-frame points (docs/architecture.md §5, the paper's Eq. 1-3).

    h = P (map_from_sensor p_sensor),  P = [0 0 1]
    var_h = J_S Sigma_S J_S^T + J_phi Sigma_phi J_phi^T

- Sigma_S is the range covariance in the sensor frame: the range variance along the pixel ray,
  var_r d d^T with d = p_sensor / |p_sensor| (on the optical axis this is the paper's diag(0, 0, var_z)).
- J_S = dh / dp_sensor = third row of the map_from_sensor rotation.
- J_phi = dh / d(roll, pitch, yaw) of the robot pose map_from_base, whose rotation block Sigma_phi is the
  rotation part of the 6x6 pose covariance. With w = R_map_from_base q (q the point in the base frame),
  a parent-frame rotation dtheta = E dphi moves the point by dtheta x w, so J_phi = (w_y, -w_x, 0) E; the yaw
  column is 0 (yaw does not change heights).
Translation uncertainty enters through the motion update of the map, not here.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.geometry.rotations import angular_rate_matrix_ypr
from reefmap.geometry.transform import PoseWithCovariance, Transform

__all__ = ["height_jacobians", "height_measurements"]


def _points(points_sensor: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(points_sensor, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points_sensor: expected shape (N, 3), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("points_sensor: contains NaN or inf")
    return p


def height_jacobians(
    points_sensor: ArrayLike, map_from_base: Transform, base_from_sensor: Transform
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Jacobians of the map-frame height of sensor-frame points.

    Args:
        points_sensor: (N, 3) metres, sensor frame.
        map_from_base: robot pose.
        base_from_sensor: camera mounting.

    Returns:
        (J_S (N, 3) dh/dp_sensor, J_phi (N, 3) dh/d(roll, pitch, yaw) of map_from_base, metres per radian).

    Raises:
        ValueError: wrong shape or non-finite points; pitch at +-90 deg.
    """
    p = _points(points_sensor)
    map_from_sensor = map_from_base @ base_from_sensor
    jac_sensor = np.broadcast_to(map_from_sensor.rotation[2], p.shape).copy()
    yaw, pitch, _ = map_from_base.ypr_rad
    if abs(np.cos(pitch)) < 1e-6:
        raise ValueError("map_from_base: pitch at +-90 deg, where yaw-pitch-roll angles are singular")
    rate = angular_rate_matrix_ypr(yaw, pitch)
    w = base_from_sensor.apply(p) @ map_from_base.rotation.T
    lever = np.column_stack([w[:, 1], -w[:, 0], np.zeros(len(w))])
    return jac_sensor, lever @ rate


def height_measurements(
    points_sensor: ArrayLike,
    range_var_m2: ArrayLike,
    map_from_base: PoseWithCovariance,
    base_from_sensor: Transform,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Map-frame points and height variances of sensor-frame points with range variances.

    Args:
        points_sensor: (N, 3) metres, sensor frame (not at the origin).
        range_var_m2: (N,) variance of the range along each point's ray, m^2, >= 0.
        map_from_base: robot pose with its 6x6 covariance (x, y, z, roll, pitch, yaw).
        base_from_sensor: camera mounting (certain).

    Returns:
        (points_map (N, 3) metres map frame, height_var_m2 (N,) m^2).

    Raises:
        ValueError: wrong shapes, NaN/inf, negative variances, a point at the sensor origin, or pitch at
            +-90 deg.
    """
    p = _points(points_sensor)
    var = np.asarray(range_var_m2, dtype=np.float64)
    if var.shape != (len(p),):
        raise ValueError(f"range_var_m2: expected shape ({len(p)},), got {var.shape}")
    if not np.all(np.isfinite(var)) or np.any(var < 0):
        raise ValueError("range_var_m2: must be finite and non-negative")
    norms = np.linalg.norm(p, axis=1)
    if np.any(norms <= 0):
        raise ValueError("points_sensor: a point lies at the sensor origin (no ray direction)")
    jac_sensor, jac_rot = height_jacobians(p, map_from_base.transform, base_from_sensor)
    along_ray = np.einsum("ij,ij->i", jac_sensor, p / norms[:, None])
    var_h = var * along_ray**2 + np.einsum("ij,jk,ik->i", jac_rot, map_from_base.rotation_covariance, jac_rot)
    points_map = (map_from_base.transform @ base_from_sensor).apply(p)
    return points_map, np.maximum(var_h, 0.0)
