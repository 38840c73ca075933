"""The terrain follower: the target height from the map's estimate and upper bound ahead, and the rate-limited
step."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.mapping.grid import GridMap
from reefmap.planning.follow import FollowConfig, depth_command, step_height

CFG = FollowConfig()


def _map(elevation: float | None = 0.1, width: float = 0.2) -> GridMap:
    grid = GridMap((5.0, 5.0), 0.05, (0.0, 0.0), ["elevation", "lower_bound", "upper_bound", "variance"])
    if elevation is not None:
        grid["elevation"][...] = elevation
        grid["upper_bound"][...] = elevation + width
    return grid


def test_a_flat_sure_map_sets_the_clearance_above_its_estimate():
    command = depth_command(_map(0.1), [0.0, 0.0, 1.0], [1.0, 0.0], CFG)
    assert command.target_m == pytest.approx(0.6) and command.highest_ahead_m == pytest.approx(0.3)
    assert command.known_fraction == 1.0


def test_an_unsure_map_keeps_the_least_clearance_above_its_upper_bound():
    command = depth_command(_map(0.1, width=0.6), [0.0, 0.0, 1.0], [1.0, 0.0], CFG)
    assert command.target_m == pytest.approx(0.7 + CFG.min_clearance_m)


def test_a_bump_counts_only_inside_the_corridor_ahead():
    grid = _map(0.0)
    x, y = grid.cell_positions()
    bump = (np.abs(x - 1.0) < 0.1) & (np.abs(y) < 0.1)
    grid["elevation"][bump] = 0.8
    grid["upper_bound"][bump] = 1.0
    assert depth_command(grid, [0.0, 0.0, 1.0], [1.0, 0.0], CFG).target_m == pytest.approx(1.3)
    # behind the vehicle, beyond the look-ahead, or beside the corridor by more than the radius: not seen
    assert depth_command(grid, [0.0, 0.0, 1.0], [-1.0, 0.0], CFG).target_m == pytest.approx(0.5)
    short = FollowConfig(look_ahead_m=1.0)
    assert depth_command(grid, [-1.0, 0.0, 1.0], [1.0, 0.0], short).target_m == pytest.approx(0.5)
    assert depth_command(grid, [0.0, 0.5, 1.0], [1.0, 0.0], CFG).target_m == pytest.approx(0.5)


def test_an_unknown_corridor_holds_the_height():
    command = depth_command(_map(None), [0.0, 0.0, 1.2], [1.0, 0.0], CFG)
    assert command.target_m == 1.2 and np.isnan(command.highest_ahead_m) and command.known_fraction == 0.0


def test_the_step_keeps_to_the_rate_limits():
    assert step_height(1.0, 3.0, 0.2, CFG) == pytest.approx(1.0 + CFG.max_climb_m_s * 0.2)
    assert step_height(1.0, 0.0, 0.2, CFG) == pytest.approx(1.0 - CFG.max_descent_m_s * 0.2)
    assert step_height(1.0, 1.01, 0.2, CFG) == pytest.approx(1.01)
    assert step_height(1.0, 0.0, 0.0, CFG) == 1.0


def test_bad_input_is_one_clear_line():
    with pytest.raises(ValueError, match=r"follow\.clearance_m: must be > 0"):
        FollowConfig(clearance_m=0.0)
    with pytest.raises(ValueError, match=r"follow\.min_clearance_m: must be > 0"):
        FollowConfig(min_clearance_m=-0.1)
    with pytest.raises(ValueError, match=r"follow\.radius_m: must be >= 0"):
        FollowConfig(radius_m=-1.0)
    with pytest.raises(ValueError, match="heading: expected a non-zero"):
        depth_command(_map(), [0.0, 0.0, 1.0], [0.0, 0.0], CFG)
    with pytest.raises(ValueError, match="position: expected 3 finite numbers"):
        depth_command(_map(), [0.0, np.nan, 1.0], [1.0, 0.0], CFG)
    with pytest.raises(ValueError, match="dt: must be a finite number >= 0"):
        step_height(1.0, 2.0, -0.1, CFG)
