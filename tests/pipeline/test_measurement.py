import numpy as np
import pytest

from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.pipeline.measurement import height_jacobians, height_measurements
from tests.conftest import random_rotation


def _height(points_sensor, map_from_base, base_from_sensor):
    return (map_from_base @ base_from_sensor).apply(points_sensor)[:, 2]


def _setup(rng):
    map_from_base = Transform.from_ypr(
        rng.uniform(-3, 3), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.normal(size=3)
    )
    base_from_sensor = Transform(random_rotation(rng), rng.normal(size=3) * 0.2)
    points = rng.normal(size=(20, 3)) + [0, 0, 2]
    return map_from_base, base_from_sensor, points


def test_sensor_jacobian_matches_finite_differences(rng):
    map_from_base, base_from_sensor, points = _setup(rng)
    jac_s, _ = height_jacobians(points, map_from_base, base_from_sensor)
    eps = 1e-6
    for k in range(3):
        d = np.zeros(3)
        d[k] = eps
        numeric = (
            _height(points + d, map_from_base, base_from_sensor) - _height(points - d, map_from_base, base_from_sensor)
        ) / (2 * eps)
        np.testing.assert_allclose(jac_s[:, k], numeric, atol=1e-8)


def test_rotation_jacobian_matches_finite_differences(rng):
    for _ in range(5):
        map_from_base, base_from_sensor, points = _setup(rng)
        _, jac_phi = height_jacobians(points, map_from_base, base_from_sensor)
        yaw, pitch, roll = map_from_base.ypr_rad
        eps = 1e-6
        for k, (d_roll, d_pitch, d_yaw) in enumerate(np.eye(3) * eps):

            def height_at(sign, d_roll=d_roll, d_pitch=d_pitch, d_yaw=d_yaw):
                r = matrix_from_ypr(yaw + sign * d_yaw, pitch + sign * d_pitch, roll + sign * d_roll)
                return _height(points, Transform(r, map_from_base.translation_m), base_from_sensor)

            numeric = (height_at(1) - height_at(-1)) / (2 * eps)
            np.testing.assert_allclose(jac_phi[:, k], numeric, atol=1e-7)
        np.testing.assert_allclose(jac_phi[:, 2], 0.0, atol=1e-12)  # yaw never changes a height


def test_variance_on_the_optical_axis_is_the_papers_diag_form():
    """Camera looking straight down: a range variance along the axis is all height variance."""
    down = Transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # optical z = map -z
    pose = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [0, 0, 2.0]))
    points_map, var_h = height_measurements(np.array([[0, 0, 1.5]]), np.array([0.09]), pose, down)
    np.testing.assert_allclose(points_map, [[0, 0, 0.5]], atol=1e-12)
    assert var_h[0] == pytest.approx(0.09)


def test_horizontal_ray_has_no_range_height_variance_but_rotation_variance():
    forward = Transform(np.column_stack([[0, -1, 0], [0, 0, -1], [1, 0, 0]]), np.zeros(3))
    cov = np.zeros((6, 6))
    cov[4, 4] = 1e-4  # pitch variance
    pose = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [0, 0, 1.0]), cov)
    _, var_h = height_measurements(np.array([[0, 0, 3.0]]), np.array([0.25]), pose, forward)
    # pitching by d lowers a point 3 m ahead by 3 d: var = 9 * 1e-4
    assert var_h[0] == pytest.approx(9e-4)


def test_variance_matches_monte_carlo(rng):
    map_from_base, base_from_sensor, _ = _setup(rng)
    cov = np.zeros((6, 6))
    a = rng.normal(size=(3, 3)) * 0.01
    cov[3:, 3:] = a @ a.T
    pose = PoseWithCovariance(map_from_base, cov)
    point = np.array([[0.3, -0.2, 2.5]])
    range_var = 0.04
    _, var_h = height_measurements(point, np.array([range_var]), pose, base_from_sensor)
    n = 100_000
    d_rpy = rng.multivariate_normal(np.zeros(3), cov[3:, 3:], n)
    d_range = rng.normal(0, np.sqrt(range_var), n)
    yaw, pitch, roll = map_from_base.ypr_rad
    rot = matrix_from_ypr(yaw + d_rpy[:, 2], pitch + d_rpy[:, 1], roll + d_rpy[:, 0])
    unit = point[0] / np.linalg.norm(point[0])
    p_sensor = point[0] + d_range[:, None] * unit
    p_base = p_sensor @ base_from_sensor.rotation.T + base_from_sensor.translation_m
    heights = np.einsum("nij,nj->ni", rot, p_base)[:, 2]
    assert np.var(heights) == pytest.approx(var_h[0], rel=0.03)


def test_errors():
    pose = PoseWithCovariance(Transform())
    with pytest.raises(ValueError, match="points_sensor"):
        height_measurements(np.zeros((2, 2)), np.zeros(2), pose, Transform())
    with pytest.raises(ValueError, match="origin"):
        height_measurements(np.zeros((1, 3)), np.zeros(1), pose, Transform())
    with pytest.raises(ValueError, match="range_var_m2"):
        height_measurements(np.ones((1, 3)), np.array([-1.0]), pose, Transform())
    with pytest.raises(ValueError, match="NaN"):
        height_measurements(np.array([[np.nan, 0, 1]]), np.zeros(1), pose, Transform())
