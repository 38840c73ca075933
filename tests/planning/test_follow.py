"""The terrain follower: the target height from the map's estimate and upper bound ahead, and the rate-limited
step."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.mapping.grid import GridMap
from reefmap.planning.follow import FollowConfig, depth_command, step_height

CFG = FollowConfig()
SPEED = 0.4
# with the defaults, the target may count on 0.5 * 0.25 / 0.4 = 0.3125 m of climb per metre ahead
CLIMB_PER_M = CFG.climb_share * CFG.max_climb_m_s / SPEED


def _map(elevation: float | None = 0.1, width: float = 0.2) -> GridMap:
    grid = GridMap((5.0, 5.0), 0.05, (0.0, 0.0), ["elevation", "lower_bound", "upper_bound", "variance"])
    if elevation is not None:
        grid["elevation"][...] = elevation
        grid["upper_bound"][...] = elevation + width
    return grid


def test_a_flat_sure_map_sets_the_clearance_above_its_estimate():
    command = depth_command(_map(0.1), [0.0, 0.0, 1.0], [1.0, 0.0], CFG, SPEED)
    assert command.target_m == pytest.approx(0.6) and command.highest_ahead_m == pytest.approx(0.3)
    assert command.known_fraction == 1.0


def test_an_unsure_map_keeps_the_least_clearance_above_its_upper_bound():
    command = depth_command(_map(0.1, width=0.6), [0.0, 0.0, 1.0], [1.0, 0.0], CFG, SPEED)
    assert command.target_m == pytest.approx(0.7 + CFG.min_clearance_m)


def test_a_bump_ahead_counts_with_the_climb_left_to_reach_it():
    grid = _map(0.0)
    x, y = grid.cell_positions()
    bump = (np.abs(x - 1.0) < 0.1) & (np.abs(y) < 0.1)
    grid["elevation"][bump] = 0.8
    grid["upper_bound"][bump] = 1.0
    # the bump's nearest cells lie 0.875 m ahead (cell centres within the 0.2 m radius of a waypoint)
    nearest = 1.0 - 0.075 - CFG.radius_m
    target = depth_command(grid, [0.0, 0.0, 1.0], [1.0, 0.0], CFG, SPEED).target_m
    assert target == pytest.approx(1.3 - CLIMB_PER_M * nearest, abs=0.05 * CLIMB_PER_M + 1e-9)
    # counting on no climb: the corridor's highest need at once
    at_once = FollowConfig(climb_share=0.0)
    assert depth_command(grid, [0.0, 0.0, 1.0], [1.0, 0.0], at_once, SPEED).target_m == pytest.approx(1.3)
    # behind the vehicle, beyond the look-ahead, or beside the corridor by more than the radius: not seen
    assert depth_command(grid, [0.0, 0.0, 1.0], [-1.0, 0.0], CFG, SPEED).target_m == pytest.approx(0.5)
    short = FollowConfig(look_ahead_m=1.0)
    assert depth_command(grid, [-1.0, 0.0, 1.0], [1.0, 0.0], short, SPEED).target_m == pytest.approx(0.5)
    assert depth_command(grid, [0.0, 0.5, 1.0], [1.0, 0.0], CFG, SPEED).target_m == pytest.approx(0.5)


def test_the_target_is_reachable_in_time_at_the_climb_rate():
    """Flying at the target's height and climbing at the limit, the vehicle is at every waypoint's need by the
    time it gets there."""
    grid = _map(0.0)
    x, _ = grid.cell_positions()
    grid["elevation"][...] = np.where(x > 0.5, 0.6 * (x - 0.5), 0.0)  # a 31 deg ramp from 0.5 m ahead
    grid["upper_bound"][...] = grid["elevation"] + 0.2
    target = depth_command(grid, [0.0, 0.0, 1.0], [1.0, 0.0], CFG, SPEED).target_m
    ahead = np.arange(0.0, CFG.look_ahead_m, 0.05)
    reachable = target + CFG.max_climb_m_s / SPEED * ahead
    need = 0.6 * np.clip(ahead + CFG.radius_m - 0.5, 0, None) + CFG.clearance_m
    assert np.all(reachable >= need - 0.05)


def test_an_unknown_corridor_holds_the_height():
    command = depth_command(_map(None), [0.0, 0.0, 1.2], [1.0, 0.0], CFG, SPEED)
    assert command.target_m == 1.2 and np.isnan(command.highest_ahead_m) and command.known_fraction == 0.0


def test_the_step_keeps_to_the_rate_limits():
    assert step_height(1.0, 3.0, 0.2, CFG) == pytest.approx(1.0 + CFG.max_climb_m_s * 0.2)
    assert step_height(1.0, 0.0, 0.2, CFG) == pytest.approx(1.0 - CFG.max_descent_m_s * 0.2)
    assert step_height(1.0, 1.01, 0.2, CFG) == pytest.approx(1.01)
    assert step_height(1.0, 0.0, 0.0, CFG) == 1.0


def test_bad_input_is_one_clear_line():
    with pytest.raises(ValueError, match=r"follow\.clearance_m: must be > 0"):
        FollowConfig(clearance_m=0.0)
    with pytest.raises(ValueError, match=r"follow\.radius_m: must be >= 0"):
        FollowConfig(radius_m=-1.0)
    with pytest.raises(ValueError, match=r"follow\.climb_share: must be in \[0, 1\]"):
        FollowConfig(climb_share=1.5)
    with pytest.raises(ValueError, match="heading: expected a non-zero"):
        depth_command(_map(), [0.0, 0.0, 1.0], [0.0, 0.0], CFG, SPEED)
    with pytest.raises(ValueError, match="position: expected 3 finite numbers"):
        depth_command(_map(), [0.0, np.nan, 1.0], [1.0, 0.0], CFG, SPEED)
    with pytest.raises(ValueError, match="speed: must be > 0"):
        depth_command(_map(), [0.0, 0.0, 1.0], [1.0, 0.0], CFG, 0.0)
    with pytest.raises(ValueError, match="dt: must be a finite number >= 0"):
        step_height(1.0, 2.0, -0.1, CFG)
