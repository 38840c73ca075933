"""Measurement update of the elevation map: 1-D Kalman fusion with Mahalanobis gating (docs/architecture.md §6).

Per point, in input order (so several points in one cell behave exactly as if added one by one):
- measurement variance is clamped below at min_variance; a measurement with variance above max_variance
  is rejected (it could never make a valid cell);
- empty cell: take the measurement;
- d = |z - h| / sigma_h > threshold: if the cell was already updated in this scan, a higher point replaces
  it and a lower one is dropped; otherwise (the cell is from an earlier scan) a cell that fewer than
  `min_support_scans` scans support yields to the measurement (it is replaced), and a supported one keeps
  its height while its variance grows by the multi-height noise, becoming unknown if that pushes it past
  max_variance;
- otherwise fuse: h+ = (var_h z + var_z h) / (var_h + var_z), var+ = var_h var_z / (var_h + var_z),
  clamped below at min_variance.
Every update that writes a height resets the cell's horizontal covariance to the minimum and stamps it.
The `support` layer counts the scans whose measurements make the cell's height: 1 for a new or replaced
height, one more for each later scan that fuses into it.
This follows ETH elevation_mapping's `ElevationMap::add`, with a scan counter in place of its time window;
the support count is ours (elevation_mapping keeps the first height of a cell against every later
disagreement, so one false match with a small variance stays for good, `MapConfig.min_support_scans`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["UPDATE_COUNTERS", "add_points"]

UPDATE_COUNTERS = (
    "new",
    "fused",
    "replaced_higher",
    "dropped_lower",
    "multi_height",
    "invalidated",
    "too_uncertain",
    "replaced_unconfirmed",
)


@numba.njit(cache=True)
def add_points(
    elevation: NDArray[np.float64],
    variance: NDArray[np.float64],
    hvar_x: NDArray[np.float64],
    hvar_y: NDArray[np.float64],
    hvar_xy: NDArray[np.float64],
    time_s: NDArray[np.float64],
    support: NDArray[np.float64],
    cell_scan: NDArray[np.int64],
    rows: NDArray[np.int64],
    cols: NDArray[np.int64],
    heights_m: NDArray[np.float64],
    var_m2: NDArray[np.float64],
    scan_id: int,
    stamp_s: float,
    min_variance_m2: float,
    max_variance_m2: float,
    mahalanobis_threshold: float,
    multi_height_noise_m2: float,
    min_horizontal_variance_m2: float,
    min_support_scans: int,
) -> NDArray[np.int64]:
    """Fuse points into the layers in place (see the module doc for the rules).

    Args:
        elevation, variance, hvar_x, hvar_y, hvar_xy, time_s, support: (rows, cols) float64 layer buffers.
        cell_scan: (rows, cols) int64, id of the scan that last wrote each cell.
        rows, cols: (N,) buffer indices of the points (all inside the buffer).
        heights_m: (N,) measured heights, metres, finite.
        var_m2: (N,) height variances, m^2, finite and >= 0.
        scan_id: id of this scan (strictly larger than earlier ones).
        stamp_s: time written into `time_s`.
        min_support_scans: a cell supported by fewer scans yields to a disagreeing later measurement (1: never).

    Returns:
        (8,) int64 counts in the order of `UPDATE_COUNTERS`.
    """
    counts = np.zeros(8, dtype=np.int64)
    for k in range(heights_m.shape[0]):
        r = rows[k]
        c = cols[k]
        z = heights_m[k]
        var_z = max(var_m2[k], min_variance_m2)
        if var_z > max_variance_m2:
            counts[6] += 1
            continue
        h = elevation[r, c]
        var_h = variance[r, c]
        if not (math.isfinite(h) and math.isfinite(var_h)):
            elevation[r, c] = z
            variance[r, c] = var_z
            support[r, c] = 1.0
            counts[0] += 1
        elif abs(z - h) > mahalanobis_threshold * math.sqrt(var_h):
            if cell_scan[r, c] == scan_id:
                if h > z:
                    counts[3] += 1
                    continue
                elevation[r, c] = z
                variance[r, c] = var_z
                support[r, c] = 1.0
                counts[2] += 1
            elif support[r, c] < min_support_scans:
                elevation[r, c] = z
                variance[r, c] = var_z
                support[r, c] = 1.0
                counts[7] += 1
            else:
                var_new = var_h + multi_height_noise_m2
                if var_new > max_variance_m2:
                    elevation[r, c] = np.nan
                    variance[r, c] = np.nan
                    hvar_x[r, c] = np.nan
                    hvar_y[r, c] = np.nan
                    hvar_xy[r, c] = np.nan
                    support[r, c] = np.nan
                    counts[5] += 1
                else:
                    variance[r, c] = var_new
                    counts[4] += 1
                continue
        else:
            elevation[r, c] = (var_h * z + var_z * h) / (var_h + var_z)
            variance[r, c] = max(var_h * var_z / (var_h + var_z), min_variance_m2)
            if cell_scan[r, c] != scan_id:
                support[r, c] += 1.0
            counts[1] += 1
        hvar_x[r, c] = min_horizontal_variance_m2
        hvar_y[r, c] = min_horizontal_variance_m2
        hvar_xy[r, c] = 0.0
        time_s[r, c] = stamp_s
        cell_scan[r, c] = scan_id
    return counts
