"""The terrain follower: the target height from the map's estimate and upper bound ahead (the corridor-wide
rule and the plan over the corridor), and the rate-limited step."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.mapping.grid import GridMap
from reefmap.planning.follow import FollowConfig, depth_command, step_height

CFG = FollowConfig(mode="corridor")
PLAN = FollowConfig()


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
    short = FollowConfig(mode="corridor", look_ahead_m=1.0)
    assert depth_command(grid, [-1.0, 0.0, 1.0], [1.0, 0.0], short).target_m == pytest.approx(0.5)
    assert depth_command(grid, [0.0, 0.5, 1.0], [1.0, 0.0], CFG).target_m == pytest.approx(0.5)


def test_an_unknown_corridor_holds_the_height():
    command = depth_command(_map(None), [0.0, 0.0, 1.2], [1.0, 0.0], CFG)
    assert command.target_m == 1.2 and np.isnan(command.highest_ahead_m) and command.known_fraction == 0.0


def test_the_plan_holds_the_clearance_over_a_flat_sure_map_and_comes_down_at_the_descent_rate():
    at_clearance = depth_command(_map(0.1), [0.0, 0.0, 0.6], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert at_clearance.planned and at_clearance.target_m == pytest.approx(0.6, abs=1e-3)
    # 0.4 m high: the plan descends at 0.1 m/s, and 0.1 m ahead is 0.25 s away
    high = depth_command(_map(0.1), [0.0, 0.0, 1.0], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert high.planned and high.target_m == pytest.approx(1.0 - 0.1 * 0.25, abs=2e-3)


def _bump(x_m: float) -> GridMap:
    grid = _map(0.0, width=0.1)
    x, y = grid.cell_positions()
    bump = (np.abs(x - x_m) < 0.1) & (np.abs(y) < 0.1)
    grid["elevation"][bump] = 0.3
    grid["upper_bound"][bump] = 0.4
    return grid


def test_the_plan_climbs_onto_a_bump_just_in_time_at_half_the_climb_rate():
    # The bump's floor (0.4 + 0.25 m) comes within the radius 0.5 m ahead: 0.15 m up at 0.125 m/s takes 0.48 m
    # of travel, so the climb starts now, at about the plan's rate.
    near = depth_command(_bump(0.8), [0.0, 0.0, 0.5], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert near.planned and 0.52 < near.target_m <= 0.5 + 0.125 * 0.25 + 1e-6
    # 0.4 m further on, the plan need not climb yet; the corridor-wide rule would go to 0.8 m at once.
    far = depth_command(_bump(1.2), [0.0, 0.0, 0.5], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert far.planned and far.target_m == pytest.approx(0.5, abs=1e-3)
    assert depth_command(_bump(1.2), [0.0, 0.0, 0.5], [1.0, 0.0], CFG).target_m == pytest.approx(0.8)


def test_without_a_plan_clearing_the_floors_the_corridor_rule_takes_over():
    wall = _map(0.0, width=0.1)
    x, _ = wall.cell_positions()
    wall["elevation"][x > 0.4] = 1.5  # 1.5 m up within 0.4 m: no plan at 0.125 m/s gets over it
    wall["upper_bound"][x > 0.4] = 1.6
    command = depth_command(wall, [0.0, 0.0, 0.5], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert not command.planned and command.target_m == pytest.approx(2.0)
    # already within the least clearance of the upper bound below it: climb by the rule
    low = depth_command(_map(0.1), [0.0, 0.0, 0.5], [1.0, 0.0], PLAN, speed_m_s=0.4)
    assert not low.planned and low.target_m == pytest.approx(0.6)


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
    with pytest.raises(ValueError, match="speed: must be > 0"):
        depth_command(_map(), [0.0, 0.0, 1.0], [1.0, 0.0], PLAN, speed_m_s=0.0)
    with pytest.raises(ValueError, match=r"follow\.mode"):
        FollowConfig(mode="fast")
    with pytest.raises(ValueError, match=r"follow\.plan_climb_share"):
        FollowConfig(plan_climb_share=1.5)
    with pytest.raises(ValueError, match=r"follow\.plan_target_ahead_m"):
        FollowConfig(plan_target_ahead_m=2.0)
