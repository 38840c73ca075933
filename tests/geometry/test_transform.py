import numpy as np
import pytest

from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.transform import PoseWithCovariance, Transform, validate_covariance
from tests.conftest import random_rotation


def _random_transform(rng):
    return Transform(random_rotation(rng, 1.2), rng.normal(size=3))


def _params(pose: Transform) -> np.ndarray:
    """(x, y, z, roll, pitch, yaw) of a transform."""
    yaw, pitch, roll = pose.ypr_rad
    return np.concatenate([pose.translation_m, [roll, pitch, yaw]])


def _from_params(p: np.ndarray) -> Transform:
    return Transform(matrix_from_ypr(p[5], p[4], p[3]), p[:3])


def _random_cov(rng, scale=1e-2):
    a = rng.normal(size=(6, 6)) * scale
    return a @ a.T


def test_compose_inverse_and_apply(rng):
    a_from_b, b_from_c = _random_transform(rng), _random_transform(rng)
    points_c = rng.normal(size=(10, 3))
    a_from_c = a_from_b @ b_from_c
    np.testing.assert_allclose(a_from_c.apply(points_c), a_from_b.apply(b_from_c.apply(points_c)), atol=1e-12)
    np.testing.assert_allclose((a_from_b @ a_from_b.inverse()).matrix, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(a_from_c.matrix, a_from_b.matrix @ b_from_c.matrix, atol=1e-12)
    np.testing.assert_allclose(Transform.from_matrix(a_from_c.matrix).matrix, a_from_c.matrix, atol=1e-12)


def test_constructors_and_errors(rng):
    t = Transform.from_ypr(0.1, 0.2, 0.3, [1, 2, 3])
    np.testing.assert_allclose(t.ypr_rad, [0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_allclose(Transform.from_quaternion(t.quaternion_xyzw, [1, 2, 3]).matrix, t.matrix, atol=1e-12)
    with pytest.raises(ValueError, match="rotation"):
        Transform(np.ones((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="translation"):
        Transform(np.eye(3), [0, np.nan, 0])
    with pytest.raises(ValueError, match="last row"):
        Transform.from_matrix(np.ones((4, 4)))


def test_validate_covariance_errors():
    with pytest.raises(ValueError, match="shape"):
        validate_covariance(np.eye(5), "c")
    with pytest.raises(ValueError, match="NaN"):
        validate_covariance(np.full((6, 6), np.nan), "c")
    bad = np.eye(6)
    bad[0, 1] = 0.5
    with pytest.raises(ValueError, match="symmetric"):
        validate_covariance(bad, "c")
    with pytest.raises(ValueError, match="positive semi-definite"):
        validate_covariance(-np.eye(6), "c")
    np.testing.assert_array_equal(validate_covariance(np.zeros((6, 6)), "c"), np.zeros((6, 6)))


def _numeric_jacobian(func, x0, eps=1e-6):
    base = func(x0)
    jac = np.zeros((len(base), len(x0)))
    for k in range(len(x0)):
        d = np.zeros(len(x0))
        d[k] = eps
        jac[:, k] = (func(x0 + d) - func(x0 - d)) / (2 * eps)
    return jac


def test_compose_covariance_matches_finite_differences(rng):
    for _ in range(10):
        a, b = _random_transform(rng), _random_transform(rng)
        cov_a, cov_b = _random_cov(rng), _random_cov(rng)
        composed = PoseWithCovariance(a, cov_a).compose(PoseWithCovariance(b, cov_b))
        pa, pb = _params(a), _params(b)
        jac_a = _numeric_jacobian(lambda p: _params(_from_params(p) @ b), pa)
        jac_b = _numeric_jacobian(lambda p: _params(a @ _from_params(p)), pb)
        expected = jac_a @ cov_a @ jac_a.T + jac_b @ cov_b @ jac_b.T
        np.testing.assert_allclose(composed.covariance, expected, atol=1e-8)
        np.testing.assert_allclose(composed.transform.matrix, (a @ b).matrix, atol=1e-12)


def test_compose_with_certain_transform_and_inverse_covariance(rng):
    for _ in range(10):
        a, b = _random_transform(rng), _random_transform(rng)
        cov = _random_cov(rng)
        composed = PoseWithCovariance(a, cov).compose(b)
        jac = _numeric_jacobian(lambda p: _params(_from_params(p) @ b), _params(a))
        np.testing.assert_allclose(composed.covariance, jac @ cov @ jac.T, atol=1e-8)
        inverse = PoseWithCovariance(a, cov).inverse()
        jac_inv = _numeric_jacobian(lambda p: _params(_from_params(p).inverse()), _params(a))
        np.testing.assert_allclose(inverse.covariance, jac_inv @ cov @ jac_inv.T, atol=1e-8)


def test_inverse_twice_is_identity_on_covariance(rng):
    pose = PoseWithCovariance(_random_transform(rng), _random_cov(rng))
    twice = pose.inverse().inverse()
    np.testing.assert_allclose(twice.covariance, pose.covariance, atol=1e-10)
    np.testing.assert_allclose(twice.transform.matrix, pose.transform.matrix, atol=1e-12)


def test_pose_rejects_bad_covariance_and_gimbal_lock():
    with pytest.raises(ValueError, match=r"PoseWithCovariance\.covariance"):
        PoseWithCovariance(Transform(), np.full((6, 6), np.inf))
    locked = Transform.from_ypr(0.0, np.pi / 2, 0.0, [0, 0, 0])
    with pytest.raises(ValueError, match="90 deg"):
        PoseWithCovariance(locked, np.eye(6) * 1e-4).inverse()
