"""The probabilistic elevation map: a `GridMap` with the layers of docs/architecture.md §6 and its three updates."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.mapping.config import MapConfig
from reefmap.mapping.fusion import fuse_layers
from reefmap.mapping.grid import BufferRegion, GridMap
from reefmap.mapping.motion import add_motion_increments
from reefmap.mapping.support import confirmed_cells
from reefmap.mapping.update import UPDATE_COUNTERS, add_points
from reefmap.mapping.visibility import cells_seen_through

__all__ = ["BASIC_LAYERS", "FUSED_LAYERS", "RAW_LAYERS", "ElevationMap", "UpdateStats", "fuse_map"]

logger = logging.getLogger(__name__)

RAW_LAYERS = (
    "elevation",
    "variance",
    "horizontal_variance_x",
    "horizontal_variance_y",
    "horizontal_variance_xy",
    "time",
    "support",
)
BASIC_LAYERS = ("elevation", "variance")
FUSED_LAYERS = ("elevation", "lower_bound", "upper_bound", "variance")


@dataclass(frozen=True)
class UpdateStats:
    """What one `ElevationMap.add` did with its points (counts)."""

    points: int
    outside: int
    new: int
    fused: int
    replaced_higher: int
    dropped_lower: int
    multi_height: int
    invalidated: int
    too_uncertain: int
    replaced_unconfirmed: int = 0


def validate_measurements(points_map: ArrayLike, var_m2: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Check point measurements: (N, 3) finite metres and (N,) finite non-negative variances.

    Returns:
        The two arrays as contiguous float64.

    Raises:
        ValueError: naming the input and the problem.
    """
    points = np.ascontiguousarray(points_map, dtype=np.float64)
    var = np.ascontiguousarray(var_m2, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points_map: expected shape (N, 3), got {points.shape}")
    if var.shape != (points.shape[0],):
        raise ValueError(f"var_m2: expected shape ({points.shape[0]},) to match points_map, got {var.shape}")
    if not np.all(np.isfinite(points)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(points), axis=1)))
        raise ValueError(f"points_map: {bad} point(s) contain NaN or inf")
    if not np.all(np.isfinite(var)):
        raise ValueError(f"var_m2: {int(np.count_nonzero(~np.isfinite(var)))} variance(s) are NaN or inf")
    if np.any(var < 0):
        raise ValueError(f"var_m2: {int(np.count_nonzero(var < 0))} variance(s) are negative")
    return points, var


class ElevationMap:
    """Robot-centric probabilistic elevation map (height, variance, horizontal covariance per cell).

    Args:
        length_m: (lx, ly) window in metres; default from `config`.
        resolution_m: cell edge in metres; default from `config`.
        config: the map parameters; `length_m` / `resolution_m` given here override its fields.
        position_m: initial window centre (x, y), metres.

    Raises:
        ValueError: invalid sizes or config.
    """

    def __init__(
        self,
        length_m: tuple[float, float] | None = None,
        resolution_m: float | None = None,
        config: MapConfig | None = None,
        position_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        config = config or MapConfig()
        overrides = {}
        if length_m is not None:
            overrides["length_m"] = tuple(float(v) for v in length_m)
        if resolution_m is not None:
            overrides["resolution_m"] = float(resolution_m)
        self.config: MapConfig = replace(config, **overrides) if overrides else config
        self.grid = GridMap(
            self.config.length_m,
            self.config.resolution_m,
            position_m,
            layers=RAW_LAYERS,
            basic_layers=BASIC_LAYERS,
        )
        self._cell_scan = np.full(self.grid.size, -1, dtype=np.int64)
        self._scan_id = 0
        self.last_stamp_s = 0.0

    # --- measurement update -----------------------------------------------------------------------------
    def add(self, points_map: ArrayLike, var_m2: ArrayLike, stamp_s: float | None = None) -> UpdateStats:
        """Fuse one scan of height measurements (docs/architecture.md §6; rules in `reefmap.mapping.update`).

        Points are processed in order; those outside the window are skipped and counted.

        Args:
            points_map: (N, 3) float, metres, map frame (x, y select the cell, z is the height).
            var_m2: (N,) float, height variance of each point, m^2 (0 is clamped to min_variance).
            stamp_s: time of the scan, seconds, written to the `time` layer; default: the last stamp.

        Returns:
            `UpdateStats` with what happened to the points.

        Raises:
            ValueError: wrong shapes, NaN/inf points or variances, negative variances, or a non-finite
                stamp; the map is left unchanged.
        """
        points, var = validate_measurements(points_map, var_m2)
        if stamp_s is not None:
            stamp_s = float(stamp_s)
            if not np.isfinite(stamp_s):
                raise ValueError(f"stamp_s: must be finite, got {stamp_s}")
        else:
            stamp_s = self.last_stamp_s
        buffer_idx, inside = self.grid.buffer_indices(points[:, :2])
        buffer_idx = buffer_idx[inside]
        self._scan_id += 1
        self.last_stamp_s = stamp_s
        cfg = self.config
        counts = add_points(
            self.grid["elevation"],
            self.grid["variance"],
            self.grid["horizontal_variance_x"],
            self.grid["horizontal_variance_y"],
            self.grid["horizontal_variance_xy"],
            self.grid["time"],
            self.grid["support"],
            self._cell_scan,
            np.ascontiguousarray(buffer_idx[:, 0]),
            np.ascontiguousarray(buffer_idx[:, 1]),
            np.ascontiguousarray(points[inside, 2]),
            np.ascontiguousarray(var[inside]),
            self._scan_id,
            stamp_s,
            cfg.min_variance_m2,
            cfg.max_variance_m2,
            cfg.mahalanobis_threshold,
            cfg.multi_height_noise_m2,
            cfg.resolved_min_horizontal_variance_m2,
            cfg.min_support_scans,
        )
        stats = UpdateStats(
            len(points), int(np.count_nonzero(~inside)), **dict(zip(UPDATE_COUNTERS, map(int, counts), strict=True))
        )
        logger.debug("add: %s", stats)
        return stats

    # --- visibility cleanup -----------------------------------------------------------------------------
    def clear_seen_through(self, sensor_origin_m: ArrayLike, points_map: ArrayLike, range_std_m: ArrayLike) -> int:
        """Clear the cells that the rays to `points_map` passed below (`reefmap.mapping.visibility`).

        Args:
            sensor_origin_m: (3,) camera centre, metres, map frame.
            points_map: (N, 3) the frame's measurements, metres, map frame.
            range_std_m: (N,) standard deviation of each measurement's range, metres.

        Returns:
            Number of cells cleared.

        Raises:
            ValueError: bad rays (`reefmap.mapping.visibility.validate_rays`); the map is left unchanged.
        """
        g = self.grid
        top_left = g.position_m + 0.5 * np.asarray(g.length_m)
        marks = cells_seen_through(
            g["elevation"],
            g["variance"],
            g.start_index,
            tuple(top_left),
            g.resolution_m,
            sensor_origin_m,
            points_map,
            range_std_m,
            self.config.visibility_margin_m,
        )
        count = int(np.count_nonzero(marks))
        if count:
            for name in RAW_LAYERS:
                g[name][marks] = np.nan
        return count

    # --- motion update ----------------------------------------------------------------------------------
    def apply_motion(self, robot_position_m: ArrayLike, covariance_increase: ArrayLike) -> int:
        """Move a robot pose covariance increase into the cells (robot-centric update, `reefmap.mapping.motion`).

        Args:
            robot_position_m: (2,) robot (x, y), metres, map frame.
            covariance_increase: (4, 4) PSD increase of the (x, y, z, yaw) covariance.

        Returns:
            Number of cells that became unknown because their variance passed max_variance.

        Raises:
            ValueError: non-finite input or a wrong shape; the map is left unchanged.
        """
        robot = np.asarray(robot_position_m, dtype=np.float64).reshape(-1)
        if robot.shape != (2,) or not np.all(np.isfinite(robot)):
            raise ValueError(f"robot_position_m: expected two finite numbers, got {robot_position_m!r}")
        increase = np.asarray(covariance_increase, dtype=np.float64)
        if increase.shape != (4, 4) or not np.all(np.isfinite(increase)):
            raise ValueError("covariance_increase: expected a finite 4x4 matrix")
        if not np.any(increase):
            return 0
        g = self.grid
        x, y = g.cell_axes()
        over = add_motion_increments(
            g["variance"],
            g["horizontal_variance_x"],
            g["horizontal_variance_y"],
            g["horizontal_variance_xy"],
            x,
            y,
            float(robot[0]),
            float(robot[1]),
            increase,
            float(self.config.max_variance_m2),
        )
        return self._invalidate_uncertain() if over else 0

    def _invalidate_uncertain(self) -> int:
        with np.errstate(invalid="ignore"):
            too_uncertain = self.grid["variance"] > self.config.max_variance_m2
        count = int(np.count_nonzero(too_uncertain))
        if count:
            for name in RAW_LAYERS:
                self.grid[name][too_uncertain] = np.nan
        return count

    # --- window -----------------------------------------------------------------------------------------
    def move(self, position_m: ArrayLike) -> list[BufferRegion]:
        """Recentre the window on `position_m` (whole cells, no copy); see `GridMap.move`.

        Raises:
            ValueError: if the position is not two finite numbers.
        """
        regions = self.grid.move(position_m)
        for region in regions:
            self._cell_scan[region.slices] = -1
        return regions

    def surface_heights(self, xy_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The raw layers' heights at map-frame positions and the variance of the surface's height there.

        The variance is the cell's own plus the square of its largest step to a 4-neighbour: on a steep face a
        point's height within the cell is not the cell's. Across the window's edge the circular buffer's
        neighbour is the window's other edge, so the edge cells count as steep.

        Args:
            xy_m: (N, 2) map-frame (x, y), metres.

        Returns:
            ((N,) heights, m; (N,) variances, m^2), NaN off the window or where it has no cell.

        Raises:
            ValueError: if the positions are not (N, 2).
        """
        elevation = self.grid["elevation"]
        index, inside = self.grid.buffer_indices(xy_m)
        rows, cols = index[:, 0], index[:, 1]
        height = np.where(inside, elevation[rows, cols], np.nan)
        size_rows, size_cols = elevation.shape
        step = np.zeros(len(height))
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            neighbour = elevation[(rows + dr) % size_rows, (cols + dc) % size_cols]
            step = np.fmax(step, np.abs(neighbour - height))
        return height, np.where(inside, self.grid["variance"][rows, cols] + step**2, np.nan)

    # --- fusion -----------------------------------------------------------------------------------------
    @property
    def cell_scan(self) -> NDArray[np.int64]:
        """(rows, cols) buffer: the number of the scan (`add` call) that last wrote each cell, -1 for none (a view)."""
        return self._cell_scan

    def fused(self) -> GridMap:
        """Fused elevation with lower and upper bounds (`fuse_map` of this map's layers).

        Returns:
            A new `GridMap` of the same geometry and start index with layers `elevation` (fused),
            `lower_bound`, `upper_bound` and `variance` (the raw cell variance), metres / m^2; NaN = unknown.
        """
        return fuse_map(self.grid, self._cell_scan, self.config)


def fuse_map(grid: GridMap, cell_scan: NDArray[np.int64], config: MapConfig) -> GridMap:
    """Fused elevation with lower and upper bounds of a grid of raw layers (docs/architecture.md §6,
    `reefmap.mapping.fusion`): the live window's and the dive map's (`reefmap.mapping.dive_map`) alike.

    With `MapConfig.min_support_scans` > 1 the cells that are not confirmed (`reefmap.mapping.support`) are left
    out (unknown, and no neighbour's fusion sees them).

    Args:
        grid: a map with the `RAW_LAYERS`, buffers in its own start index.
        cell_scan: (rows, cols) int64 buffer, the scan that last wrote each cell (-1: none).
        config: the fusion's parameters.

    Returns:
        A new `GridMap` of the grid's geometry and start index with layers `elevation` (fused), `lower_bound`,
        `upper_bound` and `variance` (the raw cell variance), metres / m^2; NaN = unknown.

    Raises:
        KeyError: a grid without the raw layers.
    """
    g = grid
    cfg = config
    raw_elevation, raw_variance = g["elevation"], g["variance"]
    if cfg.min_support_scans > 1:
        # the neighbourhood test runs on the grid in its spatial order, the layers stay in buffer order
        confirmed = confirmed_cells(
            g.unwrapped("elevation"),
            g.unwrapped("variance"),
            g.unwrapped("support"),
            g.unwrap(cell_scan),
            cfg.min_support_scans,
            cfg.support_radius_cells,
            cfg.mahalanobis_threshold,
        )
        unconfirmed = ~g.wrap(confirmed)
        raw_elevation = np.where(unconfirmed, np.nan, raw_elevation)
        raw_variance = np.where(unconfirmed, np.nan, raw_variance)
    elevation, lower, upper = fuse_layers(
        raw_elevation,
        raw_variance,
        g["horizontal_variance_x"],
        g["horizontal_variance_y"],
        g["horizontal_variance_xy"],
        g.resolution_m,
        start_index=g.start_index,
        ellipse_factor=cfg.fusion_ellipse_factor,
        min_weight=cfg.fusion_min_weight,
        bound_sigmas=cfg.fusion_bound_sigmas,
        lower_quantile=cfg.fusion_lower_quantile,
        upper_quantile=cfg.fusion_upper_quantile,
        min_horizontal_variance_m2=cfg.resolved_min_horizontal_variance_m2,
    )
    out = g.empty_like(FUSED_LAYERS, basic_layers=("elevation",))
    out["elevation"][...] = elevation
    out["lower_bound"][...] = lower
    out["upper_bound"][...] = upper
    out["variance"][...] = raw_variance
    return out
