"""Terrain following from the live map: the height a vehicle flying forward should hold, and the rate-limited
step towards it.

Each frame the corridor from the vehicle to `look_ahead_m` ahead along its heading (waypoints every map cell)
is looked up in the fused map (`reefmap.planning.clearance`, the vehicle's radius around each waypoint). Each
waypoint wants the vehicle `clearance_m` above its estimate (the fused elevation) and forbids it within
`min_clearance_m` of its upper bound: where the map is sure the two agree, where it is unsure the upper bound
keeps the vehicle off.

`mode` "plan" (the default): the heights over the corridor closest to what the waypoints want (least squares)
that stay above every waypoint's floor, at the vehicle's speed, its descent rate and half its climb rate (the
other half is the margin for the next frame's map, which may raise the plan), are planned from the vehicle's
height (`reefmap.planning.height_plan`); the plan's height `plan_target_ahead_m` ahead is the frame's target.
The plan climbs onto a coral head just in time and comes down behind it where the map has seen the way down.
Where no plan clears the floors (the vehicle already too low, or a wall the rates cannot climb), and in mode
"corridor", the target is the corridor-wide rule: `clearance_m` above the corridor's highest estimate and never
within `min_clearance_m` of its highest upper bound.

The vehicle climbs towards a higher target at up to `max_climb_m_s` and descends at up to `max_descent_m_s`
(descending slowly: a wrong low bound is the dangerous error). Where no cell of the corridor is known it holds
its height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from reefmap.mapping.grid import GridMap
from reefmap.planning.clearance import map_path_clearance
from reefmap.planning.height_plan import plan_heights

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
    mode: str = "plan"
    """"plan": a rate-limited plan over the corridor; "corridor": the corridor-wide rule alone (module docstring)."""
    plan_climb_share: float = 0.5
    """Share of `max_climb_m_s` the plan climbs at, in (0, 1]."""
    plan_target_ahead_m: float = 0.1
    """The plan's height this far ahead of the vehicle is the frame's target, metres (>= 0)."""

    def __post_init__(self) -> None:
        if self.mode not in ("plan", "corridor"):
            raise ValueError(f"follow.mode: 'plan' or 'corridor', got {self.mode!r}")
        if not (math.isfinite(self.plan_climb_share) and 0 < self.plan_climb_share <= 1):
            raise ValueError(f"follow.plan_climb_share: must be in (0, 1], got {self.plan_climb_share}")
        if not (math.isfinite(self.plan_target_ahead_m) and 0 <= self.plan_target_ahead_m <= self.look_ahead_m):
            raise ValueError(
                f"follow.plan_target_ahead_m: must be in [0, look_ahead_m], got {self.plan_target_ahead_m}"
            )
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
        planned: whether the target is the plan's (False: the corridor-wide rule's, or nothing known).
    """

    target_m: float
    highest_ahead_m: float
    known_fraction: float
    planned: bool = False


def depth_command(
    fused: GridMap, position_m: ArrayLike, heading_xy: ArrayLike, cfg: FollowConfig, speed_m_s: float = 0.4
) -> DepthCommand:
    """The height to hold, from the fused map's estimate and upper bound in the corridor ahead (module docstring).

    Args:
        fused: the live fused map (layers elevation, upper_bound).
        position_m: (3,) the vehicle's estimated position, map frame, metres.
        heading_xy: (2,) its direction of travel in the map frame (normalised here).
        cfg: the follower's settings.
        speed_m_s: the vehicle's forward speed, m/s (the plan's time between waypoints).

    Raises:
        ValueError: a position that is not 3 finite numbers, a zero heading, a speed that is not > 0, or a map
            without the layers.
    """
    if not (math.isfinite(speed_m_s) and speed_m_s > 0):
        raise ValueError(f"speed: must be > 0 m/s, got {speed_m_s}")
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
    if cfg.mode == "plan":
        planned = _planned_target(estimate, upper, float(position[2]), fused.resolution_m, speed_m_s, cfg)
        if planned is not None:
            return DepthCommand(planned, highest_upper, float(known.mean()), planned=True)
    wanted = estimate.highest_m[known & estimate.known]
    need = float(np.max(wanted)) + cfg.clearance_m if wanted.size else -math.inf
    target = max(need, highest_upper + cfg.min_clearance_m)
    return DepthCommand(target, highest_upper, float(known.mean()))


def _planned_target(
    estimate, upper, height_m: float, step_m: float, speed_m_s: float, cfg: FollowConfig
) -> float | None:
    """The plan's height `plan_target_ahead_m` ahead (module docstring), waypoints `step_m` apart; None where no
    plan clears the floors."""
    dt_s = step_m / speed_m_s
    known = estimate.known & upper.known
    floor = np.where(upper.known, upper.highest_m + cfg.min_clearance_m, -np.inf)
    wanted = np.where(known, estimate.highest_m + cfg.clearance_m, 0.0)
    climb = cfg.max_climb_m_s * cfg.plan_climb_share
    # a lattice a quarter of the smallest step between waypoints: the plan keeps the rates to a few percent
    resolution = min(climb, cfg.max_descent_m_s) * dt_s / 4.0
    dt = np.full(len(floor) - 1, dt_s)
    plan = plan_heights(wanted, floor, known.astype(np.float64), dt, height_m, climb, cfg.max_descent_m_s, resolution)
    if plan is None:
        return None
    ahead = min(len(floor) - 1, round(cfg.plan_target_ahead_m / step_m))
    return float(plan.height_m[ahead])


def step_height(height_m: float, target_m: float, dt_s: float, cfg: FollowConfig) -> float:
    """The height after `dt_s` seconds towards `target_m` at the rate limits.

    Raises:
        ValueError: a negative or non-finite time step.
    """
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt: must be a finite number >= 0 seconds, got {dt_s}")
    change = min(max(target_m - height_m, -cfg.max_descent_m_s * dt_s), cfg.max_climb_m_s * dt_s)
    return height_m + change
