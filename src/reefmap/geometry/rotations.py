"""Rotations: yaw-pitch-roll (Z-Y-X) Euler angles, matrices, quaternions and axis-angle vectors.

Conventions:
- `matrix_from_ypr(yaw, pitch, roll)` returns R = Rz(yaw) @ Ry(pitch) @ Rx(roll): the rotation that takes
  vectors of the rotated (child) frame into the parent frame. This is the "yaw-pitch-roll" convention of
  the founding paper and of ROS `tf` (`setEulerYPR` / RPY about fixed axes).
- Quaternions are scalar-last `(x, y, z, w)`, as ROS messages and scipy use, normalised, with w >= 0.
- Axis-angle vectors ("rotation vectors") are axis * angle in radians.

All functions broadcast over leading dimensions: angles of shape (...,) give matrices (..., 3, 3).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "angular_rate_matrix_ypr",
    "is_rotation_matrix",
    "matrix_from_axis_angle",
    "matrix_from_quaternion",
    "matrix_from_ypr",
    "quaternion_from_matrix",
    "skew",
    "ypr_from_matrix",
]

_IDENTITY = np.eye(3)


def _as_float(array: ArrayLike, name: str) -> NDArray[np.float64]:
    out = np.asarray(array, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name}: values must be finite, got {out!r}")
    return out


def matrix_from_ypr(yaw_rad: ArrayLike, pitch_rad: ArrayLike, roll_rad: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix R = Rz(yaw) Ry(pitch) Rx(roll).

    Args:
        yaw_rad, pitch_rad, roll_rad: (...,) radians, broadcastable.

    Returns:
        (..., 3, 3) float64 rotation matrices (child frame -> parent frame).

    Raises:
        ValueError: if an angle is not finite.
    """
    yaw, pitch, roll = np.broadcast_arrays(
        _as_float(yaw_rad, "yaw_rad"), _as_float(pitch_rad, "pitch_rad"), _as_float(roll_rad, "roll_rad")
    )
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    out = np.empty((*yaw.shape, 3, 3))
    out[..., 0, 0] = cy * cp
    out[..., 0, 1] = cy * sp * sr - sy * cr
    out[..., 0, 2] = cy * sp * cr + sy * sr
    out[..., 1, 0] = sy * cp
    out[..., 1, 1] = sy * sp * sr + cy * cr
    out[..., 1, 2] = sy * sp * cr - cy * sr
    out[..., 2, 0] = -sp
    out[..., 2, 1] = cp * sr
    out[..., 2, 2] = cp * cr
    return out


def ypr_from_matrix(matrix: ArrayLike) -> NDArray[np.float64]:
    """Yaw, pitch, roll of a rotation matrix (inverse of `matrix_from_ypr`).

    Pitch is returned in [-pi/2, pi/2], yaw and roll in (-pi, pi]. At pitch = +-pi/2 (gimbal lock) roll is
    set to 0 and yaw absorbs the remaining rotation.

    Args:
        matrix: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) float64 array of (yaw, pitch, roll) in radians.

    Raises:
        ValueError: if the input is not of shape (..., 3, 3) or not finite.
    """
    m = _as_float(matrix, "matrix")
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"matrix: expected shape (..., 3, 3), got {m.shape}")
    sin_pitch = np.clip(-m[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(sin_pitch)
    cos_pitch = np.hypot(m[..., 0, 0], m[..., 1, 0])
    locked = cos_pitch < 1e-9
    yaw = np.where(locked, np.arctan2(-m[..., 0, 1], m[..., 1, 1]), np.arctan2(m[..., 1, 0], m[..., 0, 0]))
    roll = np.where(locked, 0.0, np.arctan2(m[..., 2, 1], m[..., 2, 2]))
    return np.stack([yaw, pitch, roll], axis=-1)


def matrix_from_quaternion(quaternion_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix from a scalar-last quaternion (normalised here).

    Args:
        quaternion_xyzw: (..., 4) quaternion (x, y, z, w).

    Returns:
        (..., 3, 3) float64 rotation matrices.

    Raises:
        ValueError: wrong shape, non-finite values or a zero-norm quaternion.
    """
    q = _as_float(quaternion_xyzw, "quaternion_xyzw")
    if q.shape[-1] != 4:
        raise ValueError(f"quaternion_xyzw: expected shape (..., 4), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("quaternion_xyzw: zero-norm quaternion")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    out = np.empty((*x.shape, 3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quaternion_from_matrix(matrix: ArrayLike) -> NDArray[np.float64]:
    """Scalar-last unit quaternion (x, y, z, w) with w >= 0 of a rotation matrix.

    Uses Shepperd's method (largest-pivot branch) so that it is stable for every rotation.

    Args:
        matrix: (..., 3, 3) rotation matrices.

    Returns:
        (..., 4) float64 quaternions.

    Raises:
        ValueError: wrong shape or non-finite values.
    """
    m = _as_float(matrix, "matrix")
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"matrix: expected shape (..., 3, 3), got {m.shape}")
    flat = m.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    trace = np.trace(flat, axis1=1, axis2=2)
    diag = np.diagonal(flat, axis1=1, axis2=2)
    # Pivot on whichever of (w, x, y, z) has the largest magnitude.
    pivots = np.argmax(np.column_stack([trace, diag]), axis=1)
    for k, mk in enumerate(flat):
        p = pivots[k]
        if p == 0:
            s = 2.0 * np.sqrt(max(1.0 + trace[k], 0.0))
            w = 0.25 * s
            x = (mk[2, 1] - mk[1, 2]) / s
            y = (mk[0, 2] - mk[2, 0]) / s
            z = (mk[1, 0] - mk[0, 1]) / s
        elif p == 1:
            s = 2.0 * np.sqrt(max(1.0 + mk[0, 0] - mk[1, 1] - mk[2, 2], 0.0))
            w = (mk[2, 1] - mk[1, 2]) / s
            x = 0.25 * s
            y = (mk[0, 1] + mk[1, 0]) / s
            z = (mk[0, 2] + mk[2, 0]) / s
        elif p == 2:
            s = 2.0 * np.sqrt(max(1.0 + mk[1, 1] - mk[0, 0] - mk[2, 2], 0.0))
            w = (mk[0, 2] - mk[2, 0]) / s
            x = (mk[0, 1] + mk[1, 0]) / s
            y = 0.25 * s
            z = (mk[1, 2] + mk[2, 1]) / s
        else:
            s = 2.0 * np.sqrt(max(1.0 + mk[2, 2] - mk[0, 0] - mk[1, 1], 0.0))
            w = (mk[1, 0] - mk[0, 1]) / s
            x = (mk[0, 2] + mk[2, 0]) / s
            y = (mk[1, 2] + mk[2, 1]) / s
            z = 0.25 * s
        out[k] = (x, y, z, w)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    out[out[:, 3] < 0] *= -1.0
    return out.reshape(*m.shape[:-2], 4)


def skew(vector: ArrayLike) -> NDArray[np.float64]:
    """Cross-product matrix [v]x so that skew(v) @ u == cross(v, u).

    Args:
        vector: (..., 3).

    Returns:
        (..., 3, 3) float64.

    Raises:
        ValueError: if the last dimension is not 3.
    """
    v = np.asarray(vector, dtype=np.float64)
    if v.shape[-1] != 3:
        raise ValueError(f"vector: expected shape (..., 3), got {v.shape}")
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def matrix_from_axis_angle(rotation_vector: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of an axis-angle vector (Rodrigues' formula).

    Args:
        rotation_vector: (..., 3) axis * angle, radians.

    Returns:
        (..., 3, 3) float64 rotation matrices.

    Raises:
        ValueError: wrong shape or non-finite values.
    """
    v = _as_float(rotation_vector, "rotation_vector")
    if v.shape[-1] != 3:
        raise ValueError(f"rotation_vector: expected shape (..., 3), got {v.shape}")
    angle = np.linalg.norm(v, axis=-1)[..., None, None]
    k = skew(v)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    # Series expansions near zero keep the result smooth and exactly orthonormal to rounding.
    a = np.where(small, 1.0 - angle**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - angle**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


def is_rotation_matrix(matrix: ArrayLike, tol: float = 1e-6) -> bool:
    """True if `matrix` (3, 3) is orthonormal with determinant +1 within `tol`.

    Raises:
        Nothing; a wrong shape or non-finite input gives False.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        return False
    # every Transform is checked here, many per frame: plain arithmetic, a third of np.allclose's and det's cost;
    # the diagonal's tolerance is allclose's (atol plus its default relative 1e-5 of the identity's 1)
    gram = m.T @ m - _IDENTITY
    det = (
        m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
        - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
        + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
    )
    return bool((np.abs(gram) <= tol + 1e-5 * _IDENTITY).all() and abs(det - 1.0) < tol)


def angular_rate_matrix_ypr(yaw_rad: float, pitch_rad: float) -> NDArray[np.float64]:
    """E such that a small change (d_roll, d_pitch, d_yaw) of the ZYX angles rotates the frame by the
    parent-frame rotation vector E @ (d_roll, d_pitch, d_yaw).

    Columns, in the order (roll, pitch, yaw) of the 6x6 pose covariance: Rz Ry e_x, Rz e_y, e_z.
    Used to move Euler-angle covariances to rotation-vector covariances and back. Roll does not enter.

    Returns:
        (3, 3) float64.

    Raises:
        ValueError: if an angle is not finite.
    """
    rz = matrix_from_ypr(yaw_rad, 0.0, 0.0)
    rzy = matrix_from_ypr(yaw_rad, pitch_rad, 0.0)
    return np.column_stack([rzy[:, 0], rz[:, 1], np.array([0.0, 0.0, 1.0])])
