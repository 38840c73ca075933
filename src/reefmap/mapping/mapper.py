"""`ElevationMapper`: the per-frame driver of the map (motion update -> move window -> measurement update)."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from reefmap.geometry.transform import PoseWithCovariance
from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_map import DiveMap
from reefmap.mapping.elevation_map import ElevationMap, UpdateStats, validate_measurements
from reefmap.mapping.grid import GridMap
from reefmap.mapping.motion import covariance_increase
from reefmap.mapping.visibility import validate_rays

__all__ = ["ElevationMapper", "FrameStats"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameStats:
    """What one frame did to the map."""

    stamp_ns: int
    update: UpdateStats
    cleared_cells: int
    invalidated_by_motion: int
    seen_through: int = 0


MAX_POSITION_M = 1e8
"""Farthest a pose may lie from the map origin, metres (beyond any Earth-bound frame; the grid's cell
arithmetic overflows long before a float does)."""


class ElevationMapper:
    """Keeps an `ElevationMap` centred on the robot and feeds it frame by frame.

    Per frame: the growth of the (x, y, z, yaw) pose covariance since the previous frame goes into the
    cells (robot-centric motion update), the window is recentred on the robot, then the frame's height
    measurements are fused. Every input is checked before anything changes, so a bad frame raises and leaves
    the map exactly as it was.

    With `MapConfig.dive_map` on, the cells the window leaves are folded into `dive` before they are cleared.

    Args:
        config: map parameters (default `MapConfig()`).
        spill_dir: the dive map's spill folder (`DiveMap`); default a temporary one.
    """

    def __init__(self, config: MapConfig | None = None, spill_dir: str | None = None) -> None:
        self.config = config or MapConfig()
        self.map = ElevationMap(config=self.config)
        self.dive: DiveMap | None = DiveMap(self.map, self.config, spill_dir) if self.config.dive_map else None
        """The cells that left the window (`MapConfig.dive_map`), else None."""
        self._last_stamp_ns: int | None = None
        self._last_covariance: np.ndarray | None = None
        self._last_position_m: np.ndarray | None = None
        self.frames = 0

    @property
    def last_stamp_ns(self) -> int | None:
        """Stamp of the last accepted frame, nanoseconds."""
        return self._last_stamp_ns

    def check_frame(self, stamp_ns: object, map_from_base: object) -> int:
        """The frame's stamp as an int, once the stamp and the pose are ones the map can take; nothing changes.

        Raises:
            ValueError: a stamp that is not an integer in [0, 2^63) or not after the previous frame's; a pose
                that is not a `PoseWithCovariance`, lies farther than `MAX_POSITION_M` from the map origin, or
                is farther from the previous frame's than `MapConfig.max_speed_m_s` allows.
        """
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, int | np.integer):
            raise ValueError(f"stamp_ns: expected integer nanoseconds, got {stamp_ns!r}")
        stamp_ns = int(stamp_ns)
        if not 0 <= stamp_ns < 2**63:
            raise ValueError(f"stamp_ns: {stamp_ns} lies outside [0, 2^63) nanoseconds")
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            raise ValueError(f"stamp_ns: {stamp_ns} is not after the previous frame's {self._last_stamp_ns}")
        if not isinstance(map_from_base, PoseWithCovariance):
            raise ValueError(f"map_from_base: expected a PoseWithCovariance, got {type(map_from_base).__name__}")
        position = map_from_base.transform.translation_m
        if float(np.max(np.abs(position))) > MAX_POSITION_M:
            raise ValueError(f"map_from_base: position {position.tolist()} m lies beyond {MAX_POSITION_M:g} m")
        if self._last_position_m is not None:
            jump_m = float(np.linalg.norm(position - self._last_position_m))
            dt_s = (stamp_ns - self._last_stamp_ns) * 1e-9
            allowed_m = self.config.max_speed_m_s * dt_s + self.config.max_jump_slack_m
            if jump_m > allowed_m:
                raise ValueError(
                    f"map_from_base: the pose jumps {jump_m:.3g} m in {dt_s:.3g} s, more than max_speed_m_s "
                    f"{self.config.max_speed_m_s:g} allows ({allowed_m:.3g} m)"
                )
        return stamp_ns

    def process(
        self,
        stamp_ns: int,
        map_from_base: PoseWithCovariance,
        points_map: ArrayLike,
        var_m2: ArrayLike,
        *,
        sensor_origin_m: ArrayLike | None = None,
        range_std_m: ArrayLike | None = None,
    ) -> FrameStats:
        """Integrate one frame.

        Args:
            stamp_ns: frame time, integer nanoseconds, strictly increasing.
            map_from_base: robot pose in the map frame with its 6x6 covariance (x, y, z, roll, pitch, yaw).
            points_map: (N, 3) height measurements, metres, map frame.
            var_m2: (N,) their height variances, m^2.
            sensor_origin_m: (3,) camera centre, map frame; with `range_std_m`, enables the visibility
                cleanup of `MapConfig.visibility_cleanup` (cells the rays passed below are cleared first).
            range_std_m: (N,) range standard deviation of each measurement along its ray, metres.

        Returns:
            `FrameStats` of the frame.

        Raises:
            ValueError: a stamp or pose that `check_frame` refuses, or bad measurements; the map is left
                unchanged.
        """
        stamp_ns = self.check_frame(stamp_ns, map_from_base)
        points, var = validate_measurements(points_map, var_m2)
        cleanup = self.config.visibility_cleanup and sensor_origin_m is not None and range_std_m is not None
        if cleanup:
            origin, _, std = validate_rays(sensor_origin_m, points, range_std_m)
        previous = self._last_covariance if self._last_covariance is not None else map_from_base.covariance
        increase = covariance_increase(previous, map_from_base.covariance)
        robot_xy = map_from_base.transform.translation_m[:2]

        # Everything is validated: from here on nothing raises on user input.
        invalidated = self.map.apply_motion(robot_xy, increase)
        if self.dive is not None:
            self.dive.fold(self.map, self.map.grid.leaving_mask(robot_xy))
        cleared = self.map.move(robot_xy)
        seen_through = self.map.clear_seen_through(origin, points, std) if cleanup and len(points) else 0
        update = self.map.add(points, var, stamp_s=stamp_ns * 1e-9)
        self._last_stamp_ns = stamp_ns
        self._last_covariance = np.array(map_from_base.covariance)
        self._last_position_m = map_from_base.transform.translation_m.copy()
        self.frames += 1
        stats = FrameStats(stamp_ns, update, sum(r.size[0] * r.size[1] for r in cleared), invalidated, seen_through)
        logger.debug("frame %d: %s", self.frames, stats)
        return stats

    def fused(self) -> GridMap:
        """The fused window now (see `ElevationMap.fused`)."""
        return self.map.fused()

    def dive_raw(self) -> tuple[GridMap, np.ndarray]:
        """The whole dive's raw layers and scan numbers, the window included (`DiveMap.raw`); without the dive
        map, the window's own.

        Raises:
            ValueError: nothing mapped yet.
        """
        if self.dive is None:
            return self.map.grid.copy(), self.map.cell_scan.copy()
        return self.dive.raw(self.map)

    def fused_dive(self) -> GridMap:
        """The whole dive fused, the window included (`DiveMap.fused`); without the dive map, the window.

        Raises:
            ValueError: nothing mapped yet.
        """
        return self.map.fused() if self.dive is None else self.dive.fused(self.map)
