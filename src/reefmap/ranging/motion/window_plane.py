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
    `constant` where no plane holds."""
    out = constant.copy()
    h, w = grid.shape[0], grid.shape[1]
    for i in range(idx.shape[0]):
        c0, r0 = idx[i, 0], idx[i, 1]
        normal = np.zeros((3, 3))
        rhs = np.zeros(3)
        count = 0
        for dr in range(-reach, reach + 1):
            for dc in range(-reach, reach + 1):
                r, c = r0 + dr, c0 + dc
                if r < 0 or c < 0 or r >= h or c >= w or not np.isfinite(grid[r, c, 2]):
                    continue
                basis = np.array([1.0, grid[r, c, 0], grid[r, c, 1]])
                normal += np.outer(basis, basis)
                rhs += basis * grid[r, c, 2]
                count += 1
        if count < 3 or abs(np.linalg.det(normal)) < 1e-12 * max(normal[0, 0], 1.0) ** 3:
            continue
        coef = np.linalg.solve(normal, rhs)
        misfit = 0.0
        for dr in range(-reach, reach + 1):
            for dc in range(-reach, reach + 1):
                r, c = r0 + dr, c0 + dc
                if r < 0 or c < 0 or r >= h or c >= w or not np.isfinite(grid[r, c, 2]):
                    continue
                e = coef[0] + coef[1] * grid[r, c, 0] + coef[2] * grid[r, c, 1] - grid[r, c, 2]
                misfit += e * e
        if np.sqrt(misfit / count) > max_misfit * centre_w[i]:
            continue
        ranges = np.empty(rays.shape[1])
        ok = True
        for k in range(rays.shape[1]):
            gz = rays[i, k, 2]
            inverse = coef[0] + coef[1] * rays[i, k, 0] / gz + coef[2] * rays[i, k, 1] / gz
            if not (gz > 0 and inverse > 0):
                ok = False
                break
            ranges[k] = 1.0 / (inverse * gz)
        if ok:
            out[i] = ranges
    return out
