"""Visibility cleanup: cells that a ray of the current frame passed below are wrong (docs/architecture.md §6 addition).

A camera pixel's ray runs through open water from the sensor to the surface it hits, so every cell it passes
over lies below it there. A cell whose lower confidence limit h - 2 sigma lies above such a ray by more than a
margin therefore holds a height the scene contradicts; the usual culprit is a point the sensor model put
behind a crest, where an occlusion edge looked like a class boundary. ETH's elevation_mapping clears such
cells in its visibility cleanup; here it runs once per frame, before the frame's measurements are added.

The ray is followed from the sensor to its measured range minus two range standard deviations and two cells
(the hit itself is uncertain by that much), in horizontal steps of one cell.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["cells_seen_through", "validate_rays"]


@numba.njit(cache=True, parallel=True, error_model="numpy")
def _mark(lower, origin, points, stop, start_row, start_col, x0, y0, res, margin, marks):  # pragma: no cover
    # Rays in parallel: a cell's mark depends only on the read-only lower limits and the ray, so rays that
    # cross the same cell set it to the same value in any order.
    rows, cols = lower.shape
    for i in numba.prange(points.shape[0]):
        dx = points[i, 0] - origin[0]
        dy = points[i, 1] - origin[1]
        dz = points[i, 2] - origin[2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        horizontal = np.sqrt(dx * dx + dy * dy)
        if length <= 0.0 or horizontal <= 0.0:
            continue
        steps = int(stop[i] * horizontal / res)
        for k in range(steps):
            t = (k + 0.5) * res / horizontal
            px = origin[0] + t * dx
            py = origin[1] + t * dy
            pz = origin[2] + t * dz
            # unwrapped index: row 0 at +x, column 0 at +y (grid_map)
            ur = int(np.floor((x0 - px) / res))
            uc = int(np.floor((y0 - py) / res))
            if ur < 0 or ur >= rows or uc < 0 or uc >= cols:
                continue
            r = (ur + start_row) % rows
            c = (uc + start_col) % cols
            # NaN (an empty cell) fails the test
            if not marks[r, c] and lower[r, c] > pz + margin:
                marks[r, c] = True


def validate_rays(
    sensor_origin_m: ArrayLike, points_map: ArrayLike, range_std_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Check a frame's rays: the sensor origin, the measured points and their range standard deviations.

    Returns:
        (origin (3,), points (N, 3) contiguous, std (N,)) as float64.

    Raises:
        ValueError: naming the input that has the wrong shape, non-finite values or a negative std.
    """
    origin = np.asarray(sensor_origin_m, dtype=np.float64).reshape(-1)
    points = np.ascontiguousarray(points_map, dtype=np.float64)
    std = np.asarray(range_std_m, dtype=np.float64)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        raise ValueError(f"sensor_origin_m: expected three finite numbers, got {sensor_origin_m!r}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_map: expected shape (N, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points_map: contains NaN or inf")
    if std.shape != (len(points),) or not np.all(np.isfinite(std)) or np.any(std < 0):
        raise ValueError(f"range_std_m: expected ({len(points)},) finite range std values >= 0, got shape {std.shape}")
    return origin, points, std


def cells_seen_through(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    start_index: tuple[int, int],
    top_left_m: tuple[float, float],
    resolution_m: float,
    sensor_origin_m: ArrayLike,
    points_map: ArrayLike,
    range_std_m: ArrayLike,
    margin_m: float,
) -> NDArray[np.bool_]:
    """(rows, cols) buffer mask of the cells some ray passed below (by more than the margin).

    Args:
        elevation, variance: (rows, cols) buffer layers.
        start_index: the grid's circular-buffer start.
        top_left_m: (x, y) of the map's +x / +y corner (unwrapped cell (0, 0)'s outer corner), metres.
        resolution_m: cell size, metres.
        sensor_origin_m: (3,) the camera centre, map frame.
        points_map: (N, 3) the frame's measured points, map frame.
        range_std_m: (N,) their range standard deviations along the ray, metres.
        margin_m: clearance above the ray before a cell counts as seen through.

    Raises:
        ValueError: bad rays (`validate_rays`).
    """
    origin, points, std = validate_rays(sensor_origin_m, points_map, range_std_m)
    ranges = np.linalg.norm(points - origin, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        stop = np.clip((ranges - 2.0 * std - 2.0 * resolution_m) / ranges, 0.0, 1.0)
    stop = np.where(np.isfinite(stop), stop, 0.0)
    marks = np.zeros(elevation.shape, dtype=np.bool_)
    height = np.asarray(elevation, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        lower = np.where(np.isfinite(height), height - 2.0 * np.sqrt(np.asarray(variance, dtype=np.float64)), np.nan)
    _mark(
        lower,
        origin,
        points,
        stop,
        int(start_index[0]),
        int(start_index[1]),
        float(top_left_m[0]),
        float(top_left_m[1]),
        float(resolution_m),
        float(margin_m),
        marks,
    )
    return marks
