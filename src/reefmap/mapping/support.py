"""Which cells the fused map shows when `MapConfig.min_support_scans` asks for confirmation.

A cell is confirmed when at least `min_support_scans` scans fused into its height, or, with a radius, when a
valid cell within `radius_cells` (a square of side 2 radius + 1) that another scan wrote, or that is itself
supported, agrees with it: |h_i - h_j| <= sigmas * sqrt(var_i + var_j). Two frames that range the same patch
alike confirm each other although their points rarely fall on the same 2 cm cell; the cells of one frame's
false match do not confirm each other, and the cells other frames measured around it disagree with it.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["confirmed_cells"]


@numba.njit(cache=True)
def _confirmed(elevation, variance, support, scan, min_support, radius, sigmas, out):
    rows, cols = elevation.shape
    for i in range(rows):
        for j in range(cols):
            h = elevation[i, j]
            var = variance[i, j]
            if not (math.isfinite(h) and math.isfinite(var)):
                continue
            if support[i, j] >= min_support:
                out[i, j] = True
                continue
            found = False
            for ii in range(max(0, i - radius), min(rows, i + radius + 1)):
                for jj in range(max(0, j - radius), min(cols, j + radius + 1)):
                    if ii == i and jj == j:
                        continue
                    other = elevation[ii, jj]
                    other_var = variance[ii, jj]
                    if not (math.isfinite(other) and math.isfinite(other_var)):
                        continue
                    if scan[ii, jj] == scan[i, j] and not support[ii, jj] >= min_support:
                        continue
                    if abs(other - h) <= sigmas * math.sqrt(var + other_var):
                        found = True
                        break
                if found:
                    break
            out[i, j] = found


def confirmed_cells(
    elevation_m: NDArray[np.float64],
    variance_m2: NDArray[np.float64],
    support: NDArray[np.float64],
    scan_id: NDArray[np.int64],
    min_support_scans: int,
    radius_cells: int,
    sigmas: float,
) -> NDArray[np.bool_]:
    """(rows, cols) bool: the valid cells that are confirmed (module docstring).

    Args:
        elevation_m, variance_m2: (rows, cols) raw heights (m) and variances (m^2), NaN = unknown; the grid
            in its spatial order (unwrapped), so that neighbours in the arrays are neighbours on the ground.
        support: (rows, cols) scans behind each height (NaN where unknown).
        scan_id: (rows, cols) int, the scan that last wrote each cell.
        min_support_scans: support that confirms a cell on its own (>= 1).
        radius_cells: reach of the neighbours that may confirm it (0: none).
        sigmas: agreement in standard deviations of the difference (> 0).

    Raises:
        ValueError: arrays of different shapes, or a bad count, radius or sigmas.
    """
    arrays = [np.asarray(a) for a in (elevation_m, variance_m2, support, scan_id)]
    if len({a.shape for a in arrays}) != 1 or arrays[0].ndim != 2:
        raise ValueError(f"confirmed_cells: expected four (rows, cols) arrays, got {[a.shape for a in arrays]}")
    if min_support_scans < 1 or radius_cells < 0 or not (math.isfinite(sigmas) and sigmas > 0):
        raise ValueError(
            f"confirmed_cells: need min_support_scans >= 1, radius_cells >= 0, sigmas > 0; got "
            f"{min_support_scans}, {radius_cells}, {sigmas}"
        )
    out = np.zeros(arrays[0].shape, dtype=np.bool_)
    _confirmed(
        np.ascontiguousarray(arrays[0], dtype=np.float64),
        np.ascontiguousarray(arrays[1], dtype=np.float64),
        np.ascontiguousarray(arrays[2], dtype=np.float64),
        np.ascontiguousarray(arrays[3], dtype=np.int64),
        int(min_support_scans),
        int(radius_cells),
        float(sigmas),
        out,
    )
    return out
