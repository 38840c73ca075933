"""Clearance of a path above the map: how far each waypoint is above the highest upper bound within the
vehicle's radius, and the keep-out layer (the upper bound dilated by the radius).

A cell counts for a waypoint when its square footprint comes within `radius_m` of the waypoint (so a radius
of 0 is the cell under it): the vehicle is a disc of that radius in the horizontal plane, and a cell it would
overlap is one it could hit. A waypoint over cells without an upper bound (unobserved, or outside the map) has
no clearance: it is "unknown", and `known_fraction` says how much of its disc was observed — a pilot should
treat a partly seen disc as partly unknown. The upper bound is the map's 99 % quantile of the terrain's height
(docs/mapping.md), so the clearance is a lower bound on the true one as far as the map's bounds hold.

Everything here works on unwrapped (rows, cols) arrays with the cell centres' x of each row and y of each
column, so that the map's layers and a truth heightfield on the same cells are treated alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import maximum_filter

from reefmap.mapping.grid import GridMap

__all__ = [
    "PathClearance",
    "blocked_path_clearance",
    "keep_out",
    "map_keep_out",
    "map_path_clearance",
    "path_clearance",
]


@dataclass(frozen=True)
class PathClearance:
    """Clearance of each waypoint of a path.

    Attributes:
        clearance_m: (N,) waypoint height minus the highest upper bound within the radius, metres; NaN where
            unknown (negative: the path goes into what the map says may be terrain).
        known: (N,) True where some cell within the radius has an upper bound.
        known_fraction: (N,) share of the cells within the radius that have one.
        highest_m: (N,) that highest upper bound, metres (NaN where unknown).
    """

    clearance_m: NDArray[np.float64]
    known: NDArray[np.bool_]
    known_fraction: NDArray[np.float64]
    highest_m: NDArray[np.float64]

    @property
    def min_clearance_m(self) -> float | None:
        """The least clearance over the known waypoints (None when none is known)."""
        return float(np.min(self.clearance_m[self.known])) if self.known.any() else None

    @property
    def unknown_fraction(self) -> float:
        """Share of the waypoints with no cell within the radius."""
        return float(1.0 - self.known.mean()) if len(self.known) else 0.0


def _reach(radius_m: float, resolution_m: float) -> float:
    """The distance within which a cell's square counts: the radius, and a cell just touching the disc (a
    waypoint on a cell boundary touches the cells on both sides, whatever the rounding of the axes).

    Raises:
        ValueError: a negative or non-finite radius, or a resolution that is not > 0.
    """
    if not (math.isfinite(radius_m) and radius_m >= 0):
        raise ValueError(f"radius: must be a finite number >= 0 metres, got {radius_m}")
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution: must be > 0 metres, got {resolution_m}")
    return float(radius_m) + 1e-9 * resolution_m


def _check_upper(upper_m: ArrayLike) -> NDArray[np.float64]:
    upper = np.asarray(upper_m, dtype=np.float64)
    if upper.ndim != 2:
        raise ValueError(f"upper bound: expected (rows, cols) cells, got shape {upper.shape}")
    if np.isinf(upper).any():
        raise ValueError("upper bound: holds infinite heights")
    return upper


def path_clearance(
    upper_m: ArrayLike,
    x_m: ArrayLike,
    y_m: ArrayLike,
    resolution_m: float,
    path_map: ArrayLike,
    radius_m: float,
) -> PathClearance:
    """Clearance of each waypoint above the highest upper bound of the cells within the radius.

    Args:
        upper_m: (rows, cols) upper bound of each cell, metres; NaN where the map has none.
        x_m: (rows,) x of the cell centres of each row; y_m: (cols,) y of each column; metres, map frame.
        resolution_m: cell side, metres.
        path_map: (N, 3) waypoints (x, y, z) in the map frame, metres.
        radius_m: the vehicle's horizontal radius, metres (>= 0).

    Returns:
        `PathClearance`.

    Raises:
        ValueError: a path that is not (N, 3) finite numbers, a bad radius or resolution, or layers whose shape
            does not match the axes.
    """
    upper = _check_upper(upper_m)
    x = np.asarray(x_m, dtype=np.float64).reshape(-1)
    y = np.asarray(y_m, dtype=np.float64).reshape(-1)
    if upper.shape != (len(x), len(y)):
        raise ValueError(f"upper bound: expected ({len(x)}, {len(y)}) cells to match the axes, got {upper.shape}")
    reach = _reach(radius_m, resolution_m)
    path = _checked_path(path_map)
    if upper.size == 0:
        return _unknown(len(path))
    highest, fraction = _disc_highest(upper, x, y, resolution_m, path, reach)
    return PathClearance(path[:, 2] - highest, np.isfinite(highest), fraction, highest)


def _disc_highest(
    upper: NDArray, x: NDArray, y: NDArray, resolution_m: float, path: NDArray, reach: float
) -> tuple[NDArray, NDArray]:
    """Per waypoint the highest finite value of the cells whose square comes within `reach` of it (NaN: none)
    and the finite share of those cells, all waypoints at once: the rows (columns) a disc can touch are a run of
    the sorted axis, found by binary search and gathered into a fixed window."""
    half = 0.5 * resolution_m
    # a cell wider than the reach: the window may hold a cell too many, never one too few; the gaps decide
    rows = _window(x, path[:, 0], reach + half + resolution_m)
    cols = _window(y, path[:, 1], reach + half + resolution_m)
    gap_x = np.maximum(np.abs(x[np.clip(rows, 0, len(x) - 1)] - path[:, :1]) - half, 0.0)
    gap_y = np.maximum(np.abs(y[np.clip(cols, 0, len(y) - 1)] - path[:, 1:2]) - half, 0.0)
    inside = (gap_x[:, :, None] ** 2 + gap_y[:, None, :] ** 2 <= reach * reach) & (
        (rows >= 0)[:, :, None] & (cols >= 0)[:, None, :]
    )
    values = upper[np.clip(rows, 0, None)[:, :, None], np.clip(cols, 0, None)[:, None, :]]
    seen = inside & np.isfinite(values)
    cells = inside.sum(axis=(1, 2))
    highest = np.where(seen, values, -np.inf).max(axis=(1, 2), initial=-np.inf)
    fraction = np.divide(seen.sum(axis=(1, 2)), cells, out=np.zeros(len(path)), where=cells > 0)
    return np.where(np.isfinite(highest), highest, np.nan), fraction


def _window(axis: NDArray, centre: NDArray, half_width: float) -> NDArray[np.int64]:
    """(N, W) indices of the axis entries within `half_width` of each centre (a run of the sorted axis), -1 in
    the unused tail of each row's window."""
    order = np.argsort(axis, kind="stable")
    ranked = axis[order]
    low = np.searchsorted(ranked, centre - half_width, side="left")
    high = np.searchsorted(ranked, centre + half_width, side="right")
    width = int(np.max(high - low, initial=0))
    index = low[:, None] + np.arange(max(width, 1))
    valid = index < high[:, None]
    return np.where(valid, order[np.clip(index, 0, len(axis) - 1)], -1)


def keep_out(upper_m: ArrayLike, resolution_m: float, radius_m: float) -> NDArray[np.float64]:
    """The upper bound dilated by the radius: at each cell the highest upper bound of the cells whose square
    comes within `radius_m` of its centre; NaN where none of them has one.

    Args:
        upper_m: (rows, cols) upper bound of each cell, metres; NaN where the map has none.
        resolution_m: cell side, metres.
        radius_m: the vehicle's horizontal radius, metres (>= 0).

    Returns:
        (rows, cols) metres: a vehicle's centre at height z above a cell clears the terrain by z minus this.

    Raises:
        ValueError: a bad radius or resolution, or a layer that is not 2-D or holds infinities.
    """
    upper = _check_upper(upper_m)
    reach = _reach(radius_m, resolution_m)
    # the farthest cell whose square the disc touches; from the reach, so that a radius of whole half-cells
    # (0.35 m at 0.1 m, whose quotient rounds to 3.4999...) keeps the cells it touches
    cells = int(math.floor(reach / resolution_m + 0.5))
    offsets = np.arange(-cells, cells + 1) * resolution_m
    gap = np.maximum(np.abs(offsets) - 0.5 * resolution_m, 0.0)
    footprint = gap[:, None] ** 2 + gap[None, :] ** 2 <= reach * reach
    filled = np.where(np.isfinite(upper), upper, -np.inf)
    dilated = maximum_filter(filled, footprint=footprint, mode="constant", cval=-np.inf)
    return np.where(np.isfinite(dilated), dilated, np.nan)


def map_path_clearance(
    fused: GridMap,
    path_map: ArrayLike,
    radius_m: float,
    layer: str = "upper_bound",
    values_m: ArrayLike | None = None,
) -> PathClearance:
    """`path_clearance` over a map's layer (default: the fused upper bound), or over `values_m`, heights on the
    map's cells in its buffer order (a truth heightfield on the same cells, say).

    Raises:
        ValueError: the map has no such layer, `values_m` of another shape than the map, or as `path_clearance`.
    """
    if values_m is None:
        values = _layer(fused, layer)
    else:
        buffer = np.asarray(values_m, dtype=np.float64)
        if buffer.shape != fused.size:
            raise ValueError(f"values: expected the map's {fused.size} cells, got {buffer.shape}")
        values = fused.unwrap(buffer)
    x, y = _unwrapped_axes(fused)
    return path_clearance(values, x, y, fused.resolution_m, path_map, radius_m)


def blocked_path_clearance(
    path_map: ArrayLike,
    radius_m: float,
    block_around: Callable[[NDArray[np.float64], float], GridMap | None],
    layer: str = "upper_bound",
    chunk_m: float = 5.0,
) -> PathClearance:
    """`map_path_clearance` over a map too large to hold at once (a tiled dive): the path cut into runs of
    consecutive waypoints that span at most `chunk_m` in x and in y, each run's clearance on the part of the
    map around it, `block_around(xy, margin_m)` (the cells within `margin_m` of the (n, 2) points, or None where
    the map has none there). The same per waypoint as on the whole map, when each part holds every map cell
    within the radius of its waypoints.

    Raises:
        ValueError: as `map_path_clearance`, or a chunk length that is not finite and > 0.
    """
    path = _checked_path(path_map)
    if not (math.isfinite(chunk_m) and chunk_m > 0):
        raise ValueError(f"chunk_m: must be finite and > 0, got {chunk_m}")
    _reach(radius_m, 1.0)  # the radius checked before any part is read
    parts = [_unknown(0)]
    for run in _runs(path[:, :2], chunk_m):
        block = block_around(path[run, :2], float(radius_m))
        part = path[run]
        parts.append(_unknown(len(part)) if block is None else map_path_clearance(block, part, radius_m, layer))
    return PathClearance(*(np.concatenate([getattr(part, name) for part in parts]) for name in _FIELDS))


def _checked_path(path_map: ArrayLike) -> NDArray[np.float64]:
    """(N, 3) float64 waypoints.

    Raises:
        ValueError: a path that is not (N, 3) finite numbers.
    """
    path = np.asarray(path_map, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 3:
        raise ValueError(f"path: expected (N, 3) waypoints (x, y, z), got shape {path.shape}")
    if not np.isfinite(path).all():
        raise ValueError("path: holds NaN or infinite coordinates")
    return path


def _unknown(n: int) -> PathClearance:
    """n waypoints over no map cell."""
    return PathClearance(np.full(n, np.nan), np.zeros(n, bool), np.zeros(n), np.full(n, np.nan))


_FIELDS = ("clearance_m", "known", "known_fraction", "highest_m")


def _runs(xy: NDArray[np.float64], chunk_m: float) -> list[slice]:
    """Consecutive waypoints in runs whose x and y each span at most `chunk_m`."""
    runs, start = [], 0
    low = high = None
    for k, point in enumerate(xy):
        low = point if low is None else np.minimum(low, point)
        high = point if high is None else np.maximum(high, point)
        if np.any(high - low > chunk_m):
            runs.append(slice(start, k))
            start, low, high = k, point, point
    if len(xy):
        runs.append(slice(start, len(xy)))
    return runs


def map_keep_out(fused: GridMap, radius_m: float, layer: str = "upper_bound") -> NDArray[np.float64]:
    """`keep_out` of a fused map's upper bound, (rows, cols) in the map's buffer order.

    Raises:
        ValueError: the map has no such layer, or as `keep_out`.
    """
    return fused.wrap(keep_out(_layer(fused, layer), fused.resolution_m, radius_m))


def _layer(fused: GridMap, layer: str) -> NDArray[np.float64]:
    if layer not in fused:
        raise ValueError(f"map: has no {layer!r} layer (layers: {', '.join(fused.layers)}); a fused map has one")
    return fused.unwrapped(layer)


def _unwrapped_axes(grid: GridMap) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """x of each unwrapped row and y of each unwrapped column (the rows run from +x to -x): the buffer's axes
    rolled to start at the window's first cell, without the whole grid of cell positions."""
    x, y = grid.cell_axes()
    rows, cols = grid.start_index
    return np.roll(x, -rows), np.roll(y, -cols)
