"""Rigid transforms `a_from_b` and poses with a 6x6 covariance.

A `Transform` named `a_from_b` maps points of frame b into frame a: `p_a = a_from_b @ p_b`, and
`a_from_c = a_from_b @ b_from_c`.

`PoseWithCovariance` is a transform plus the covariance of its six parameters in the order
(x, y, z, roll, pitch, yaw): translation in the parent frame (metres) and the Z-Y-X Euler angles (radians),
the layout of ROS `geometry_msgs/PoseWithCovariance`. Composition and inversion propagate the covariance
to first order; the derivation perturbs the rotation on the left by a parent-frame rotation vector
dtheta = E(yaw, pitch) d(roll, pitch, yaw) (see `angular_rate_matrix_ypr`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.geometry.rotations import (
    angular_rate_matrix_ypr,
    is_rotation_matrix,
    matrix_from_quaternion,
    matrix_from_ypr,
    quaternion_from_matrix,
    skew,
    ypr_from_matrix,
)

__all__ = ["PoseWithCovariance", "Transform", "validate_covariance"]

# Below this |cos(pitch)| the ZYX angles are singular and their covariance cannot be propagated.
_GIMBAL_COS_MIN = 1e-6


@dataclass(frozen=True)
class Transform:
    """A rigid transform `a_from_b` as rotation (3, 3) and translation (3,) in metres.

    Attributes:
        rotation: (3, 3) float64 orthonormal matrix, frame b axes expressed in frame a.
        translation_m: (3,) float64, origin of frame b in frame a, metres.
    """

    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3))
    translation_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        rotation = np.array(self.rotation, dtype=np.float64)
        translation = np.array(self.translation_m, dtype=np.float64).reshape(-1)
        if rotation.shape != (3, 3) or not is_rotation_matrix(rotation, tol=1e-6):
            raise ValueError(f"Transform.rotation: not a 3x3 rotation matrix: {rotation!r}")
        if translation.shape != (3,) or not np.all(np.isfinite(translation)):
            raise ValueError(f"Transform.translation_m: expected 3 finite values, got {translation!r}")
        rotation.flags.writeable = False
        translation.flags.writeable = False
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation_m", translation)

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> Transform:
        """From a homogeneous (4, 4) matrix.

        Raises:
            ValueError: wrong shape, last row not (0, 0, 0, 1), or rotation block not a rotation.
        """
        m = np.asarray(matrix, dtype=np.float64)
        if m.shape != (4, 4):
            raise ValueError(f"matrix: expected shape (4, 4), got {m.shape}")
        if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)):
            raise ValueError(f"matrix: last row must be (0, 0, 0, 1), got {m[3]}")
        return cls(m[:3, :3], m[:3, 3])

    @classmethod
    def from_ypr(cls, yaw_rad: float, pitch_rad: float, roll_rad: float, translation_m: ArrayLike) -> Transform:
        """From Z-Y-X Euler angles (radians) and a translation (3,) in metres.

        Raises:
            ValueError: non-finite input.
        """
        return cls(matrix_from_ypr(yaw_rad, pitch_rad, roll_rad), np.asarray(translation_m, dtype=np.float64))

    @classmethod
    def from_quaternion(cls, quaternion_xyzw: ArrayLike, translation_m: ArrayLike) -> Transform:
        """From a scalar-last quaternion (x, y, z, w) and a translation (3,) in metres.

        Raises:
            ValueError: zero or non-finite quaternion, bad translation.
        """
        return cls(matrix_from_quaternion(quaternion_xyzw), np.asarray(translation_m, dtype=np.float64))

    @property
    def matrix(self) -> NDArray[np.float64]:
        """(4, 4) homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.translation_m
        return out

    @property
    def ypr_rad(self) -> NDArray[np.float64]:
        """(3,) yaw, pitch, roll in radians."""
        return ypr_from_matrix(self.rotation)

    @property
    def quaternion_xyzw(self) -> NDArray[np.float64]:
        """(4,) scalar-last unit quaternion."""
        return quaternion_from_matrix(self.rotation)

    def inverse(self) -> Transform:
        """`b_from_a` of this `a_from_b`."""
        return Transform(self.rotation.T, -self.rotation.T @ self.translation_m)

    def __matmul__(self, other: Transform) -> Transform:
        """`a_from_c = a_from_b @ b_from_c`."""
        if not isinstance(other, Transform):
            return NotImplemented
        return Transform(self.rotation @ other.rotation, self.rotation @ other.translation_m + self.translation_m)

    def apply(self, points_b: ArrayLike) -> NDArray[np.float64]:
        """Map points of frame b into frame a.

        Args:
            points_b: (N, 3) or (3,) metres in frame b.

        Returns:
            Same shape, metres in frame a.

        Raises:
            ValueError: if the last dimension is not 3.
        """
        p = np.asarray(points_b, dtype=np.float64)
        if p.shape[-1] != 3:
            raise ValueError(f"points_b: expected shape (..., 3), got {p.shape}")
        return p @ self.rotation.T + self.translation_m


def validate_covariance(covariance: ArrayLike, name: str, size: int = 6, tol: float = 1e-9) -> NDArray[np.float64]:
    """Check that a covariance is (size, size), finite, symmetric and positive semi-definite.

    Args:
        covariance: the matrix to check.
        name: what to call it in the error message.
        size: expected dimension.
        tol: relative tolerance for symmetry and for negative eigenvalues.

    Returns:
        The matrix as float64, exactly symmetrised.

    Raises:
        ValueError: naming `name` and the problem (shape, non-finite, asymmetric, not PSD).
    """
    c = np.array(covariance, dtype=np.float64)
    if c.shape != (size, size):
        raise ValueError(f"{name}: expected shape ({size}, {size}), got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError(f"{name}: contains NaN or inf")
    scale = max(float(np.max(np.abs(np.diag(c)))), 1e-300)
    if np.max(np.abs(c - c.T)) > tol * scale + 1e-15:
        raise ValueError(f"{name}: not symmetric (max |C - C^T| = {np.max(np.abs(c - c.T)):.3g})")
    c = 0.5 * (c + c.T)
    min_eig = float(np.min(np.linalg.eigvalsh(c)))
    if min_eig < -tol * scale - 1e-15:
        raise ValueError(f"{name}: not positive semi-definite (smallest eigenvalue {min_eig:.3g})")
    return c


def _euler_to_rotvec_jacobian(rotation: NDArray[np.float64]) -> NDArray[np.float64]:
    yaw, pitch, _ = ypr_from_matrix(rotation)
    if abs(np.cos(pitch)) < _GIMBAL_COS_MIN:
        raise ValueError("pose covariance: pitch is at +-90 deg, where yaw-pitch-roll angles are singular")
    return angular_rate_matrix_ypr(yaw, pitch)


@dataclass(frozen=True)
class PoseWithCovariance:
    """A pose `parent_from_child` with the 6x6 covariance of (x, y, z, roll, pitch, yaw).

    Attributes:
        transform: the pose as a `Transform`.
        covariance: (6, 6) float64, symmetric positive semi-definite; translation in metres^2 (parent
            frame), angles in rad^2 (Z-Y-X Euler angles), cross terms in m rad.
    """

    transform: Transform
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.zeros((6, 6)))

    def __post_init__(self) -> None:
        if not isinstance(self.transform, Transform):
            raise ValueError(f"PoseWithCovariance.transform: expected a Transform, got {type(self.transform)}")
        cov = validate_covariance(self.covariance, "PoseWithCovariance.covariance")
        cov.flags.writeable = False
        object.__setattr__(self, "covariance", cov)

    @property
    def rotation_covariance(self) -> NDArray[np.float64]:
        """(3, 3) covariance of (roll, pitch, yaw), rad^2."""
        return self.covariance[3:, 3:].copy()

    def _rotvec_jacobian(self) -> NDArray[np.float64]:
        """(6, 6) map from (dx, dy, dz, droll, dpitch, dyaw) to (dt, dtheta) with dtheta a rotation vector."""
        jac = np.eye(6)
        jac[3:, 3:] = _euler_to_rotvec_jacobian(self.transform.rotation)
        return jac

    def compose(self, other: PoseWithCovariance | Transform) -> PoseWithCovariance:
        """`a_from_c = self (a_from_b) ∘ other (b_from_c)`, the two errors independent, to first order.

        A plain `Transform` counts as certain (zero covariance), e.g. a calibrated `base_from_sensor`.

        Raises:
            ValueError: if the composed pitch is at +-90 deg (Euler angles singular).
        """
        other_pose = other if isinstance(other, PoseWithCovariance) else PoseWithCovariance(other)
        rot_a = self.transform.rotation
        composed = self.transform @ other_pose.transform
        e_c_inv = np.linalg.inv(_euler_to_rotvec_jacobian(composed.rotation))
        # Rotation-vector perturbations (left, parent frame): theta_c = theta_a + R_a theta_b,
        # t_c = t_a + theta_a x (R_a t_b) + R_a t_b'.
        jac_a = np.zeros((6, 6))
        jac_a[:3, :3] = np.eye(3)
        jac_a[:3, 3:] = -skew(rot_a @ other_pose.transform.translation_m)
        jac_a[3:, 3:] = np.eye(3)
        jac_b = np.zeros((6, 6))
        jac_b[:3, :3] = rot_a
        jac_b[3:, 3:] = rot_a
        out_jac = np.eye(6)
        out_jac[3:, 3:] = e_c_inv
        full_a = out_jac @ jac_a @ self._rotvec_jacobian()
        cov = full_a @ self.covariance @ full_a.T
        if np.any(other_pose.covariance):
            full_b = out_jac @ jac_b @ other_pose._rotvec_jacobian()
            cov = cov + full_b @ other_pose.covariance @ full_b.T
        return PoseWithCovariance(composed, 0.5 * (cov + cov.T))

    def inverse(self) -> PoseWithCovariance:
        """`child_from_parent` with its covariance, to first order.

        Raises:
            ValueError: if the inverse's pitch is at +-90 deg (Euler angles singular).
        """
        rot = self.transform.rotation
        inv = self.transform.inverse()
        e_inv_inv = np.linalg.inv(_euler_to_rotvec_jacobian(inv.rotation))
        # (R exp(theta))^-1 = exp(-R^T theta) R^T; t_inv' = -R^T t' - R^T [t]x theta.
        jac = np.zeros((6, 6))
        jac[:3, :3] = -rot.T
        jac[:3, 3:] = -rot.T @ skew(self.transform.translation_m)
        jac[3:, 3:] = -rot.T
        out_jac = np.eye(6)
        out_jac[3:, 3:] = e_inv_inv
        full = out_jac @ jac @ self._rotvec_jacobian()
        cov = full @ self.covariance @ full.T
        return PoseWithCovariance(inv, 0.5 * (cov + cov.T))
