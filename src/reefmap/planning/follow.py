"""Terrain following from the live map: the height a vehicle flying forward should hold, and the rate-limited
step towards it.

Each frame the corridor from the vehicle to `look_ahead_m` ahead along its heading (waypoints every map cell)
is looked up in the fused map (`reefmap.planning.clearance`, the vehicle's radius around each waypoint). A
waypoint d metres ahead needs the vehicle at `clearance_m` above the map's highest estimate there (the fused
elevation) and never closer than `min_clearance_m` to its highest upper bound: where the map is sure the two
agree, where it is unsure the upper bound keeps the vehicle off. The vehicle can climb `max_climb_m_s /
speed` metres per metre flown, so it needs to be at waypoint d's height less that climb now: the target is the
largest of those over the corridor (`climb_share` of the climb rate, to keep a margin), rather than the
corridor's highest point at once, which would fly over every hollow before a rise. The vehicle climbs towards a
higher target at up to `max_climb_m_s` and descends at up to `max_descent_m_s`. Where no cell of the corridor
is known it holds its height.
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
    climb_share: float = 0.5
    """Share of `max_climb_m_s` the target counts on for the corridor ahead (1: just in time, 0: the corridor's
    highest need at once)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.climb_share) and 0.0 <= self.climb_share <= 1.0):
            raise ValueError(f"follow.climb_share: must be in [0, 1], got {self.climb_share}")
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


def depth_command(
    fused: GridMap, position_m: ArrayLike, heading_xy: ArrayLike, cfg: FollowConfig, speed_m_s: float
) -> DepthCommand:
    """The height to hold, from the fused map's estimate and upper bound in the corridor ahead (module docstring).

    Args:
        fused: the live fused map (layers elevation, upper_bound).
        position_m: (3,) the vehicle's estimated position, map frame, metres.
        heading_xy: (2,) its direction of travel in the map frame (normalised here).
        cfg: the follower's settings.
        speed_m_s: the vehicle's forward speed, m/s (how fast the corridor comes).

    Raises:
        ValueError: a position that is not 3 finite numbers, a zero heading, a speed that is not > 0, or a map
            without the layers.
    """
    position = np.asarray(position_m, dtype=np.float64).reshape(-1)
    heading = np.asarray(heading_xy, dtype=np.float64).reshape(-1)
    if position.shape != (3,) or not np.isfinite(position).all():
        raise ValueError(f"position: expected 3 finite numbers, got {position_m!r}")
    length = float(np.linalg.norm(heading)) if heading.shape == (2,) else 0.0
    if not (math.isfinite(length) and length > 0):
        raise ValueError(f"heading: expected a non-zero (2,) direction, got {heading_xy!r}")
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ValueError(f"speed: must be > 0 m/s, got {speed_m_s}")
    steps = np.arange(0.0, cfg.look_ahead_m + 1e-9, fused.resolution_m)
    corridor = np.column_stack(
        [position[0] + steps * heading[0] / length, position[1] + steps * heading[1] / length, np.zeros(len(steps))]
    )
    upper = map_path_clearance(fused, corridor, cfg.radius_m)
    if not upper.known.any():
        return DepthCommand(float(position[2]), math.nan, 0.0)
    estimate = map_path_clearance(fused, corridor, cfg.radius_m, layer="elevation")
    need = np.fmax(estimate.highest_m + cfg.clearance_m, upper.highest_m + cfg.min_clearance_m)
    climb_by_then = cfg.climb_share * cfg.max_climb_m_s / speed_m_s * steps
    known = upper.known
    target = float(np.max(need[known] - climb_by_then[known]))
    return DepthCommand(target, float(np.max(upper.highest_m[known])), float(known.mean()))


def step_height(height_m: float, target_m: float, dt_s: float, cfg: FollowConfig) -> float:
    """The height after `dt_s` seconds towards `target_m` at the rate limits.

    Raises:
        ValueError: a negative or non-finite time step.
    """
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt: must be a finite number >= 0 seconds, got {dt_s}")
    change = min(max(target_m - height_m, -cfg.max_descent_m_s * dt_s), cfg.max_climb_m_s * dt_s)
    return height_m + change
