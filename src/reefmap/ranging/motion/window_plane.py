"""The surface a match's window sees: a plane through the source's ranged cells around the window.

The pose refinement predicts where each block of a source cell's window lands in the reference
(`pose_refine.match_cells`), and that prediction is the window's shape in the alignment (`match_align`). With
every block at the cell's own range the window is a piece of a sphere about the camera, not the floor it lies
on: on a slanted floor the predicted shape is off by the floor's foreshortening, and the aligned matches of the
analytic floor of the tests are 0.15 px off instead of 0.04. The inverse depth of a plane is linear in the
normalised image coordinates (n . X = d and X = z (x, y, 1) give 1 / z = (n_x x + n_y y + n_z) / d), so a
least-squares fit of 1 / z = a + b x + c y to the ranged cells within a window's reach is the plane they lie
on, and each block's range follows from it. A window with fewer than three cells around it, cells in a line,
or a fit whose cells stray from it by more than `max_misfit` of their inverse depth keeps the cell's range for
every block (a face's edge, where no plane holds the window).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["window_ranges"]


def window_ranges(
    cell_index: NDArray,
    cell_rays: NDArray,
    cell_range_m: NDArray,
    all_index: NDArray,
    all_rays: NDArray,
    all_range_m: NDArray,
    block_rays: NDArray,
    reach_blocks: int,
    max_misfit: float,
) -> NDArray[np.float64]:
    """(N, K) the range of each of the K blocks of each cell's window, metres (module docstring).

    Args:
        cell_index: (N, 2) integer block (column, row) of the cells whose windows are wanted.
        cell_rays: (N, 3) their unit rays; cell_range_m: (N,) their ranges along them.
        all_index, all_rays, all_range_m: (M, 2), (M, 3), (M,) every ranged cell of the source, the same way
            (the cells themselves among them).
        block_rays: (N, K, 3) unit rays of each window's blocks.
        reach_blocks: the cells within this many blocks of a window's centre, in each direction, enter its plane.
        max_misfit: the largest rms misfit of a window's cells to its plane, as a share of the cell's inverse
            depth, for the plane to be used.

    Raises:
        ValueError: arrays whose lengths or shapes do not agree, or a negative reach.
    """
    idx = np.asarray(cell_index, dtype=np.int64).reshape(-1, 2)
    every = np.asarray(all_index, dtype=np.int64).reshape(-1, 2)
    rays = np.asarray(block_rays, dtype=np.float64)
    n = len(idx)
    if rays.ndim != 3 or rays.shape[0] != n or rays.shape[2] != 3:
        raise ValueError(f"window_ranges: expected ({n}, K, 3) block rays, got {rays.shape}")
    if len(every) != len(all_range_m) or len(every) != len(all_rays) or len(cell_range_m) != n:
        raise ValueError("window_ranges: cells, rays and ranges must agree in length")
    if reach_blocks < 0:
        raise ValueError(f"window_ranges: reach_blocks must be >= 0, got {reach_blocks}")
    constant = np.repeat(np.asarray(cell_range_m, dtype=np.float64)[:, None], rays.shape[1], axis=1)
    if n == 0 or len(every) < 3:
        return constant
    lo = every.min(axis=0) - reach_blocks
    shape = tuple(every.max(axis=0) - lo + reach_blocks + 1)
    # inverse depth and normalised coordinates of the ranged cells on their block grid (NaN: not ranged)
    grid = np.full((shape[1], shape[0], 3), np.nan)
    g = np.asarray(all_rays, dtype=np.float64)
    depth = np.asarray(all_range_m, dtype=np.float64) * g[:, 2]
    usable = np.isfinite(depth) & (depth > 0)
    cols, rows = (every[usable] - lo).T
    grid[rows, cols] = np.column_stack([g[usable, 0] / g[usable, 2], g[usable, 1] / g[usable, 2], 1.0 / depth[usable]])
    centre = np.asarray(cell_rays, dtype=np.float64)
    centre_w = 1.0 / (np.asarray(cell_range_m, dtype=np.float64) * centre[:, 2])
    return _planes(grid, idx - lo, centre_w, rays, constant, int(reach_blocks), float(max_misfit))


@numba.njit(cache=True, error_model="numpy")
def _planes(grid, idx, centre_w, rays, constant, reach, max_misfit):  # pragma: no cover - compiled
    """Each window's plane fitted to the grid cells within `reach` of its centre and its blocks' ranges on it;
    `constant` where no plane holds. The normal equations of 1 / z = a + b x + c y are summed as scalars and
    solved by Cramer's rule (no arrays per window), the misfit from the same sums."""
    out = constant.copy()
    h, w = grid.shape[0], grid.shape[1]
    for i in range(idx.shape[0]):
        c0, r0 = idx[i, 0], idx[i, 1]
        n = sx = sy = sxx = sxy = syy = sv = sxv = syv = svv = 0.0
        for r in range(max(r0 - reach, 0), min(r0 + reach + 1, h)):
            for c in range(max(c0 - reach, 0), min(c0 + reach + 1, w)):
                v = grid[r, c, 2]
                if not np.isfinite(v):
                    continue
                x, y = grid[r, c, 0], grid[r, c, 1]
                n += 1.0
                sx += x
                sy += y
                sxx += x * x
                sxy += x * y
                syy += y * y
                sv += v
                sxv += x * v
                syv += y * v
                svv += v * v
        if n < 3:
            continue
        # the normal matrix [[n, sx, sy], [sx, sxx, sxy], [sy, sxy, syy]] and its cofactors
        c00 = sxx * syy - sxy * sxy
        c01 = sxy * sy - sx * syy
        c02 = sx * sxy - sxx * sy
        det = n * c00 + sx * c01 + sy * c02
        spread = (sxx - sx * sx / n) * (syy - sy * sy / n)
        if not (spread > 0 and det > 1e-9 * n * spread):
            continue  # the cells in a line, or one point
        c11 = n * syy - sy * sy
        c12 = sx * sy - n * sxy
        c22 = n * sxx - sx * sx
        a = (c00 * sv + c01 * sxv + c02 * syv) / det
        b = (c01 * sv + c11 * sxv + c12 * syv) / det
        g = (c02 * sv + c12 * sxv + c22 * syv) / det
        # sum of squared misfits: v.v - 2 coef.rhs + coef.N.coef, and N coef = rhs at the solution
        square = svv - (a * sv + b * sxv + g * syv)
        if math.sqrt(max(square, 0.0) / n) > max_misfit * centre_w[i]:
            continue
        ranges = np.empty(rays.shape[1])
        ok = True
        for k in range(rays.shape[1]):
            gz = rays[i, k, 2]
            inverse = a + b * rays[i, k, 0] / gz + g * rays[i, k, 1] / gz
            if not (gz > 0 and inverse > 0):
                ok = False
                break
            ranges[k] = 1.0 / (inverse * gz)
        if ok:
            out[i] = ranges
    return out
