"""Robot-centric motion update (docs/architecture.md §6, after Fankhauser et al. 2018 / elevation_mapping's
`RobotMotionMapUpdater`).

The robot pose is kept certain relative to the map; the growth of its covariance between two updates is
moved into the cells instead. Only (x, y, z, yaw) enter: roll and pitch are observable from gravity.
A cell at r = p_cell - p_robot (map frame) displaced by a robot error (dt, dyaw) appears at
dp = dt_xy + dyaw * (-r_y, r_x), so with J = [[1, 0, 0, -r_y], [0, 1, 0, r_x]]:
    horizontal covariance += J dSigma J^T,   height variance += dSigma_zz.
Unlike elevation_mapping, the x-y and translation-yaw cross terms of dSigma are kept.
A covariance that shrinks (a loop closure, a reset) does not shrink the cells: dSigma is projected onto the
positive semi-definite cone first, so variances never fall and never become NaN.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.geometry.transform import validate_covariance

__all__ = ["REDUCED_POSE_INDICES", "add_motion_increments", "covariance_increase", "motion_increments"]

# Indices of (x, y, z, yaw) in the (x, y, z, roll, pitch, yaw) pose covariance.
REDUCED_POSE_INDICES = (0, 1, 2, 5)


def covariance_increase(previous_cov: ArrayLike, current_cov: ArrayLike) -> NDArray[np.float64]:
    """PSD part of the growth of the reduced (x, y, z, yaw) pose covariance.

    Args:
        previous_cov, current_cov: (6, 6) pose covariances (x, y, z, roll, pitch, yaw).

    Returns:
        (4, 4) float64 positive semi-definite increase of (x, y, z, yaw).

    Raises:
        ValueError: if either covariance is not a finite symmetric PSD 6x6 matrix.
    """
    prev = validate_covariance(previous_cov, "previous pose covariance")
    cur = validate_covariance(current_cov, "pose covariance")
    idx = np.ix_(REDUCED_POSE_INDICES, REDUCED_POSE_INDICES)
    delta = cur[idx] - prev[idx]
    eigval, eigvec = np.linalg.eigh(0.5 * (delta + delta.T))
    return (eigvec * np.clip(eigval, 0.0, None)) @ eigvec.T


def motion_increments(
    cell_x_m: NDArray[np.float64],
    cell_y_m: NDArray[np.float64],
    robot_position_m: ArrayLike,
    increase: NDArray[np.float64],
) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Variance increments of every cell for a reduced pose covariance increase.

    Args:
        cell_x_m, cell_y_m: (rows, cols) cell centres, metres, map frame.
        robot_position_m: (2,) robot (x, y), metres, map frame.
        increase: (4, 4) PSD increase of (x, y, z, yaw), m^2 / m rad / rad^2.

    Returns:
        (dvar_z scalar m^2, dvar_x, dvar_y, dvar_xy each (rows, cols) m^2).

    Raises:
        ValueError: if `increase` is not 4x4 and finite.
    """
    d = np.asarray(increase, dtype=np.float64)
    if d.shape != (4, 4) or not np.all(np.isfinite(d)):
        raise ValueError(f"covariance increase: expected a finite 4x4 matrix, got shape {d.shape}")
    robot = np.asarray(robot_position_m, dtype=np.float64)
    rx = cell_x_m - robot[0]
    ry = cell_y_m - robot[1]
    dxx, dyy, dxy = d[0, 0], d[1, 1], d[0, 1]
    dxw, dyw, dww = d[0, 3], d[1, 3], d[3, 3]
    dvar_x = dxx - 2.0 * ry * dxw + ry * ry * dww
    dvar_y = dyy + 2.0 * rx * dyw + rx * rx * dww
    dvar_xy = dxy + rx * dxw - ry * dyw - rx * ry * dww
    return float(d[2, 2]), dvar_x, dvar_y, dvar_xy


@numba.njit(cache=True)
def add_motion_increments(
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    cell_x_m: NDArray[np.float64],
    cell_y_m: NDArray[np.float64],
    robot_x_m: float,
    robot_y_m: float,
    increase: NDArray[np.float64],
    max_variance_m2: float,
) -> int:
    """Add `motion_increments` to the layers in place, in one pass over the cells (the same expressions, so the
    same values; the numpy form with its full-map temporaries took 65.8 ms on the demo's 1300 x 400 map, this
    2.9 ms, alternating in one process on a 2 GHz Xeon).

    Args:
        variance, hvar_x, hvar_y, hvar_xy: (rows, cols) float64 layers, m^2; updated in place.
        cell_x_m: (rows,) x of each row's cell centres; cell_y_m: (cols,) y of each column's (`GridMap.cell_axes`).
        robot_x_m, robot_y_m: robot position, metres, map frame.
        increase: (4, 4) finite PSD increase of (x, y, z, yaw) (the caller checks it).
        max_variance_m2: the count threshold.

    Returns:
        The number of cells whose height variance now exceeds max_variance_m2 (NaN cells never do).
    """
    rows, cols = variance.shape
    dzz = increase[2, 2]
    dxx, dyy, dxy = increase[0, 0], increase[1, 1], increase[0, 1]
    dxw, dyw, dww = increase[0, 3], increase[1, 3], increase[3, 3]
    over = 0
    for i in range(rows):
        rx = cell_x_m[i] - robot_x_m
        for j in range(cols):
            ry = cell_y_m[j] - robot_y_m
            variance[i, j] += dzz
            hvar_x[i, j] += dxx - 2.0 * ry * dxw + ry * ry * dww
            hvar_y[i, j] += dyy + 2.0 * rx * dyw + rx * rx * dww
            hvar_xy[i, j] += dxy + rx * dxw - ry * dyw - rx * ry * dww
            if variance[i, j] > max_variance_m2:
                over += 1
    return over
