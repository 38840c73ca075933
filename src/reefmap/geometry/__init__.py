"""Geometry: rotations (yaw-pitch-roll Z-Y-X), rigid transforms with covariance, the pinhole camera."""

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.rotations import (
    matrix_from_axis_angle,
    matrix_from_quaternion,
    matrix_from_ypr,
    quaternion_from_matrix,
    ypr_from_matrix,
)
from reefmap.geometry.transform import PoseWithCovariance, Transform, validate_covariance

__all__ = [
    "PinholeCamera",
    "PoseWithCovariance",
    "Transform",
    "matrix_from_axis_angle",
    "matrix_from_quaternion",
    "matrix_from_ypr",
    "quaternion_from_matrix",
    "validate_covariance",
    "ypr_from_matrix",
]
