from dataclasses import replace

import numpy as np
import pytest

from reefmap.mapping.elevation_map import ElevationMap
from reefmap.mapping.motion import covariance_increase, motion_increments


def _filled(size_m=(1.0, 1.0)):
    emap = ElevationMap(size_m, 0.02)
    g = emap.grid
    x, y = g.cell_positions()
    points = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    emap.add(points, np.full(x.size, 1e-4))
    return emap


def _cov(x=0.0, y=0.0, z=0.0, yaw=0.0, roll=0.0):
    return np.diag([x, y, z, roll, 0.0, yaw])


def test_translation_growth_is_uniform_and_yaw_grows_with_distance():
    emap = _filled()
    before = emap.grid["horizontal_variance_x"].copy()
    emap.apply_motion((0.0, 0.0), covariance_increase(_cov(), _cov(x=1e-4, z=4e-4)))
    np.testing.assert_allclose(emap.grid["horizontal_variance_x"], before + 1e-4)
    np.testing.assert_allclose(emap.grid["variance"], 1e-4 + 4e-4)
    emap.apply_motion((0.0, 0.0), covariance_increase(_cov(), _cov(yaw=1e-2)))
    x, y = emap.grid.cell_positions()
    # a yaw error moves a cell at (x, y) perpendicular to its bearing: var_x += y^2 var_yaw, var_y += x^2 var_yaw
    np.testing.assert_allclose(emap.grid["horizontal_variance_x"], before + 1e-4 + y**2 * 1e-2)
    np.testing.assert_allclose(emap.grid["horizontal_variance_y"], before + x**2 * 1e-2)
    np.testing.assert_allclose(emap.grid["horizontal_variance_xy"], -x * y * 1e-2)


def test_increments_match_monte_carlo(rng):
    """Sample (dt, dyaw) from the increase, displace a cell rigidly about the robot, compare covariances."""
    a = rng.normal(size=(4, 4)) * np.array([0.02, 0.03, 0.01, 0.05])
    increase = a @ a.T
    robot = np.array([0.4, -0.3])
    cell = np.array([[1.3]]), np.array([[0.2]])
    _, var_x, var_y, cov_xy = motion_increments(cell[0], cell[1], robot, increase)
    samples = rng.multivariate_normal(np.zeros(4), increase, 400_000)
    r = np.array([cell[0][0, 0], cell[1][0, 0]]) - robot
    yaw = samples[:, 3]
    rotated = np.column_stack([np.cos(yaw) * r[0] - np.sin(yaw) * r[1], np.sin(yaw) * r[0] + np.cos(yaw) * r[1]])
    displaced = rotated + samples[:, :2] - r
    empirical = np.cov(displaced.T)
    np.testing.assert_allclose(
        [var_x[0, 0], var_y[0, 0], cov_xy[0, 0]],
        [empirical[0, 0], empirical[1, 1], empirical[0, 1]],
        rtol=0.03,
        atol=2e-6,
    )


def test_shrinking_covariance_never_reduces_variance():
    increase = covariance_increase(_cov(x=1e-2, yaw=1e-3), _cov(x=1e-3, yaw=2e-3))
    assert np.all(np.linalg.eigvalsh(increase) >= -1e-15)
    assert increase[0, 0] == pytest.approx(0.0, abs=1e-15)
    assert increase[3, 3] == pytest.approx(1e-3)


def test_zero_and_tiny_covariances_never_make_nan():
    emap = _filled((0.4, 0.4))
    valid_before = emap.grid.valid_mask().copy()
    emap.apply_motion((0.0, 0.0), covariance_increase(np.zeros((6, 6)), np.zeros((6, 6))))
    emap.apply_motion((0.0, 0.0), covariance_increase(np.zeros((6, 6)), np.eye(6) * 1e-300))
    np.testing.assert_array_equal(emap.grid.valid_mask(), valid_before)
    fused = emap.fused()
    assert np.all(np.isfinite(fused["elevation"][valid_before]))


def test_non_finite_covariance_is_rejected_and_map_unchanged():
    emap = _filled((0.4, 0.4))
    before = emap.grid["variance"].copy()
    bad = np.eye(6)
    bad[5, 5] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        covariance_increase(np.zeros((6, 6)), bad)
    with pytest.raises(ValueError, match="finite"):
        emap.apply_motion((0.0, 0.0), np.full((4, 4), np.inf))
    with pytest.raises(ValueError, match="robot_position_m"):
        emap.apply_motion((np.nan, 0.0), np.eye(4))
    np.testing.assert_array_equal(emap.grid["variance"], before)


def test_growth_beyond_max_variance_makes_cells_unknown():
    emap = _filled((0.4, 0.4))
    invalidated = emap.apply_motion((0.0, 0.0), covariance_increase(_cov(), _cov(z=10.0)))
    assert invalidated == emap.grid.size[0] * emap.grid.size[1]
    assert not emap.grid.valid_mask().any()


def test_compiled_update_equals_numpy_increments_on_a_wrapped_window(rng):
    """`apply_motion` (one compiled pass) against the numpy `motion_increments` on full-map cell positions,
    after the window has moved so that the buffer wraps: the same values, bit for bit; and only the cells
    pushed past max_variance become unknown."""
    emap = _filled((0.6, 0.4))
    emap.move((0.23, -0.11))
    g = emap.grid
    assert all(g.start_index)
    g["variance"][...] = rng.uniform(1e-5, 1e-3, g.size)
    g["variance"][:3] = np.nan
    a = rng.normal(size=(4, 4)) * np.array([0.02, 0.03, 0.01, 0.05])
    increase = a @ a.T
    robot = np.array([0.31, -0.05])
    x, y = g.cell_positions()
    dvar_z, dvar_x, dvar_y, dvar_xy = motion_increments(x, y, robot, increase)
    expected = {
        "variance": g["variance"] + dvar_z,
        "horizontal_variance_x": g["horizontal_variance_x"] + dvar_x,
        "horizontal_variance_y": g["horizontal_variance_y"] + dvar_y,
        "horizontal_variance_xy": g["horizontal_variance_xy"] + dvar_xy,
    }
    threshold = float(np.nanquantile(expected["variance"], 0.9))
    emap.config = replace(emap.config, max_variance_m2=threshold)
    over = np.nan_to_num(expected["variance"], nan=0.0) > threshold
    invalidated = emap.apply_motion(robot, increase)
    assert invalidated == np.count_nonzero(over) > 0
    for name, values in expected.items():
        np.testing.assert_array_equal(g[name][~over], values[~over], err_msg=name)
        assert np.all(np.isnan(g[name][over])), name
