"""Terrain following from the live map: the height a vehicle flying forward should hold, and the rate-limited
step towards it.

Each frame the corridor from the vehicle to `look_ahead_m` ahead along its heading (waypoints every map cell)
is looked up in the fused map (`reefmap.planning.clearance`, the vehicle's radius around each waypoint). The
target is `clearance_m` above the corridor's highest estimate (the fused elevation), and never closer than
`min_clearance_m` to its highest upper bound: where the map is sure the two agree, where it is unsure the upper
bound keeps the vehicle off. The vehicle climbs towards a higher target at up to `max_climb_m_s` and descends at
up to `max_descent_m_s` (descending slowly: a wrong low bound is the dangerous error). Where no cell of the
corridor is known it holds its height. The highest upper bound is one cell's: plan on a map that shows confirmed
cells (`MapConfig.min_support_scans` 2 with a `support_radius_cells`, as `reefmap experiment follow` does), or a
single frame's false cell in the water ahead sets it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from reefmap.mapping.grid import GridMap
from reefmap.planning.clearance import map_path_clearance

__all__ = ["DepthCommand", "FollowConfig", "depth_command", "step_height"]


@dataclass(frozen=True)
class FollowConfig:
    """Terrain following (`reefmap experiment follow`)."""

    clearance_m: float = 0.5
    """Height to keep above the map's estimate of the terrain (the fused elevation), metres."""
    min_clearance_m: float = 0.25
    """Least height above the map's upper bound, metres: the safety margin where the map is unsure."""
    look_ahead_m: float = 1.5
    """Length of the corridor ahead whose upper bound sets the height, metres."""
    radius_m: float = 0.2
    """The vehicle's horizontal radius, metres."""
    max_climb_m_s: float = 0.25
    """Fastest climb, m/s (a small ROV's heave)."""
    max_descent_m_s: float = 0.1
    """Fastest descent, m/s."""

    def __post_init__(self) -> None:
        for name in ("clearance_m", "min_clearance_m", "look_ahead_m", "max_climb_m_s", "max_descent_m_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"follow.{name}: must be > 0, got {value}")
        if not (math.isfinite(self.radius_m) and self.radius_m >= 0):
            raise ValueError(f"follow.radius_m: must be >= 0, got {self.radius_m}")


@dataclass(frozen=True)
class DepthCommand:
    """The height a frame commands.

    Attributes:
        target_m: the height to go to, metres (the current one where nothing ahead is known).
        highest_ahead_m: the highest upper bound in the corridor, metres (NaN: none known).
        known_fraction: share of the corridor's waypoints with a known cell.
    """

    target_m: float
    highest_ahead_m: float
    known_fraction: float


def depth_command(fused: GridMap, position_m: ArrayLike, heading_xy: ArrayLike, cfg: FollowConfig) -> DepthCommand:
    """The height to hold, from the fused map's estimate and upper bound in the corridor ahead (module docstring).

    Args:
        fused: the live fused map (layers elevation, upper_bound).
        position_m: (3,) the vehicle's estimated position, map frame, metres.
        heading_xy: (2,) its direction of travel in the map frame (normalised here).
        cfg: the follower's settings.

    Raises:
        ValueError: a position that is not 3 finite numbers, a zero heading, or a map without the layers.
    """
    position = np.asarray(position_m, dtype=np.float64).reshape(-1)
    heading = np.asarray(heading_xy, dtype=np.float64).reshape(-1)
    if position.shape != (3,) or not np.isfinite(position).all():
        raise ValueError(f"position: expected 3 finite numbers, got {position_m!r}")
    length = float(np.linalg.norm(heading)) if heading.shape == (2,) else 0.0
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"heading: expected a non-zero (2,) direction, got {heading_xy!r}")
    steps = np.arange(0.0, cfg.look_ahead_m + 1e-9, fused.resolution_m)
    corridor = np.column_stack(
        [position[0] + steps * heading[0] / length, position[1] + steps * heading[1] / length, np.zeros(len(steps))]
    )
    upper = map_path_clearance(fused, corridor, cfg.radius_m)
    if not upper.known.any():
        return DepthCommand(float(position[2]), math.nan, 0.0)
    estimate = map_path_clearance(fused, corridor, cfg.radius_m, layer="elevation")
    known = upper.known
    highest_upper = float(np.max(upper.highest_m[known]))
    target = max(float(np.max(estimate.highest_m[known])) + cfg.clearance_m, highest_upper + cfg.min_clearance_m)
    return DepthCommand(target, highest_upper, float(known.mean()))


def step_height(height_m: float, target_m: float, dt_s: float, cfg: FollowConfig) -> float:
    """The height after `dt_s` seconds towards `target_m` at the rate limits.

    Raises:
        ValueError: a negative or non-finite time step.
    """
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt: must be a finite number >= 0 seconds, got {dt_s}")
    change = min(max(target_m - height_m, -cfg.max_descent_m_s * dt_s), cfg.max_climb_m_s * dt_s)
    return height_m + change
