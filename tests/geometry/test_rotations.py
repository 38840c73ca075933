import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from reefmap.geometry.rotations import (
    angular_rate_matrix_ypr,
    is_rotation_matrix,
    matrix_from_axis_angle,
    matrix_from_quaternion,
    matrix_from_ypr,
    quaternion_from_matrix,
    skew,
    ypr_from_matrix,
)
from tests.conftest import random_rotation

angles = st.floats(-np.pi, np.pi, allow_nan=False)
pitches = st.floats(-1.5, 1.5, allow_nan=False)


def test_ypr_matches_scipy_intrinsic_zyx(rng):
    for _ in range(50):
        yaw, pitch, roll = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        expected = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_matrix()
        np.testing.assert_allclose(matrix_from_ypr(yaw, pitch, roll), expected, atol=1e-12)


def test_ypr_single_axes():
    np.testing.assert_allclose(matrix_from_ypr(np.pi / 2, 0, 0) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(matrix_from_ypr(0, np.pi / 2, 0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(matrix_from_ypr(0, 0, np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


@given(angles, pitches, angles)
def test_ypr_round_trip(yaw, pitch, roll):
    ypr = ypr_from_matrix(matrix_from_ypr(yaw, pitch, roll))
    np.testing.assert_allclose(matrix_from_ypr(*ypr), matrix_from_ypr(yaw, pitch, roll), atol=1e-9)
    assert abs(ypr[1] - pitch) < 1e-9


def test_ypr_gimbal_lock_still_reconstructs():
    m = matrix_from_ypr(0.3, np.pi / 2, 0.2)
    np.testing.assert_allclose(matrix_from_ypr(*ypr_from_matrix(m)), m, atol=1e-9)


def test_vectorised_shapes(rng):
    yaw = rng.uniform(-1, 1, (4, 5))
    assert matrix_from_ypr(yaw, 0.1, 0.2).shape == (4, 5, 3, 3)
    assert ypr_from_matrix(matrix_from_ypr(yaw, 0.1, 0.2)).shape == (4, 5, 3)


def test_quaternion_matches_scipy_and_round_trips(rng):
    for _ in range(50):
        m = random_rotation(rng)
        q = quaternion_from_matrix(m)
        expected = Rotation.from_matrix(m).as_quat()
        expected *= np.sign(expected[3]) or 1.0
        np.testing.assert_allclose(q, expected, atol=1e-10)
        np.testing.assert_allclose(matrix_from_quaternion(q), m, atol=1e-12)
    # the 180-degree rotations exercise every pivot branch
    for axis in np.eye(3):
        m = matrix_from_axis_angle(axis * np.pi)
        np.testing.assert_allclose(matrix_from_quaternion(quaternion_from_matrix(m)), m, atol=1e-12)


def test_quaternion_errors():
    with pytest.raises(ValueError, match="zero-norm"):
        matrix_from_quaternion([0, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        matrix_from_quaternion([1, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        matrix_from_ypr(np.nan, 0, 0)


def test_axis_angle_matches_scipy(rng):
    for _ in range(30):
        v = rng.normal(size=3) * rng.uniform(0, 3)
        np.testing.assert_allclose(matrix_from_axis_angle(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(matrix_from_axis_angle([1e-12, 0, 0]), np.eye(3), atol=1e-11)


def test_skew_is_cross_product(rng):
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-14)


def test_is_rotation_matrix():
    assert is_rotation_matrix(np.eye(3))
    assert not is_rotation_matrix(np.diag([1, 1, -1]))
    assert not is_rotation_matrix(np.ones((3, 3)))
    assert not is_rotation_matrix(np.eye(4))
    assert not is_rotation_matrix(np.full((3, 3), np.nan))


@given(st.integers(0, 2**32 - 1), st.floats(-8, -3))
def test_is_rotation_matrix_agrees_with_numpys_allclose_and_det(seed, log_noise):
    """The plain-arithmetic check against the reference it stands for, on rotations perturbed around the
    tolerance."""
    rng = np.random.default_rng(seed)
    m = random_rotation(rng) + 10.0**log_noise * rng.normal(size=(3, 3))
    reference = np.allclose(m.T @ m, np.eye(3), atol=1e-6) and abs(np.linalg.det(m) - 1.0) < 1e-6
    assert is_rotation_matrix(m) == reference


def test_angular_rate_matrix_is_the_euler_derivative(rng):
    """E dphi must equal the parent-frame rotation vector of R(phi + dphi) R(phi)^T (finite differences)."""
    for _ in range(20):
        yaw, pitch, roll = rng.uniform(-3, 3), rng.uniform(-1.4, 1.4), rng.uniform(-3, 3)
        base = matrix_from_ypr(yaw, pitch, roll)
        rate = angular_rate_matrix_ypr(yaw, pitch)
        eps = 1e-6
        for k, delta in enumerate(np.eye(3) * eps):  # order (roll, pitch, yaw)
            perturbed = matrix_from_ypr(yaw + delta[2], pitch + delta[1], roll + delta[0])
            rotvec = Rotation.from_matrix(perturbed @ base.T).as_rotvec() / eps
            np.testing.assert_allclose(rotvec, rate[:, k], atol=1e-5)
