"""The rate-limited height plan: analytic profiles, a brute-force reference on a tiny lattice, infeasible
floors, bad input. (Its use over a whole line against a continuous QP is tests/eval/test_follow_floor.py.)"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from reefmap.planning.height_plan import plan_heights


def test_a_reachable_wanted_profile_is_flown_exactly():
    wanted = np.array([1.0, 1.0, 1.1, 1.2, 1.2, 1.15])
    plan = plan_heights(wanted, np.full(6, -np.inf), np.ones(6), np.ones(5), 1.0, 0.1, 0.05, 0.005)
    np.testing.assert_allclose(plan.height_m, wanted, atol=1e-9)
    assert plan.cost_m2 == pytest.approx(0.0, abs=1e-12)


def test_the_plan_keeps_the_rates_and_stays_above_the_floor():
    rng = np.random.default_rng(3)
    wanted = 1.0 + np.cumsum(rng.normal(0, 0.2, 40))
    floor = wanted - 0.3 + rng.normal(0, 0.1, 40)
    floor[0] = 0.0
    plan = plan_heights(wanted, floor, np.ones(40), np.full(39, 0.5), 1.0, 0.2, 0.1, 0.002)
    steps = np.diff(plan.height_m)
    assert steps.max() <= 0.2 * 0.5 + 1e-9 and steps.min() >= -0.1 * 0.5 - 1e-9
    assert np.all(plan.height_m > floor) and plan.height_m[0] == 1.0
    assert plan.cost_m2 == pytest.approx(float(np.sum((plan.height_m - wanted) ** 2)))


def test_the_plan_is_the_best_of_every_profile_on_a_small_lattice():
    """Brute force over every profile of 5 points on a 0.1 m lattice (steps of -1, 0, +1, +2 lattice steps)."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        wanted = rng.uniform(0.0, 0.6, 5)
        floor = np.concatenate([[-np.inf], rng.uniform(-0.3, 0.3, 4)])
        weight = rng.uniform(0.0, 1.0, 5)
        plan = plan_heights(wanted, floor, weight, np.ones(4), 0.0, 0.2, 0.1, 0.1)
        best = np.inf
        for moves in itertools.product((-1, 0, 1, 2), repeat=4):
            h = 0.1 * np.concatenate([[0], np.cumsum(moves)])
            if np.all(h > floor):
                best = min(best, float(np.sum(weight * (h - wanted) ** 2)))
        if plan is None:
            assert best == np.inf
        else:
            assert plan.cost_m2 == pytest.approx(best, abs=1e-9)


def test_unweighted_points_only_bound_the_plan():
    wanted = np.array([0.0, 5.0, 5.0, 0.0])  # the middle points' wishes do not count
    plan = plan_heights(wanted, np.full(4, -np.inf), np.array([1.0, 0.0, 0.0, 1.0]), np.ones(3), 0.0, 1.0, 1.0, 0.1)
    np.testing.assert_allclose(plan.height_m, 0.0, atol=1e-9)


def test_a_floor_out_of_reach_has_no_plan():
    floor = np.array([-np.inf, -np.inf, 1.0])  # 1 m up in two steps of 0.2 m at most
    assert plan_heights(np.zeros(3), floor, np.ones(3), np.ones(2), 0.0, 0.2, 0.2, 0.01) is None
    # a start at the first point's floor is not above it
    assert plan_heights(np.zeros(2), np.array([0.0, -np.inf]), np.ones(2), np.ones(1), 0.0, 0.2, 0.2, 0.01) is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"wanted_m": [0.0, np.nan]}, "wanted"),
        ({"floor_m": [0.0, np.inf]}, "floor"),
        ({"weight": [1.0, -1.0]}, "weight"),
        ({"dt_s": [0.0]}, "dt"),
        ({"dt_s": [1.0, 1.0]}, "dt"),
        ({"start_m": np.inf}, "start"),
        ({"climb_m_s": -0.1}, "rates"),
        ({"resolution_m": 0.5}, "resolution"),
        ({"resolution_m": 1e-9}, "resolution"),
    ],
)
def test_bad_input_is_one_clear_line(kwargs, message):
    args = {
        "wanted_m": [0.0, 0.1],
        "floor_m": [-1.0, -1.0],
        "weight": [1.0, 1.0],
        "dt_s": [1.0],
        "start_m": 0.0,
        "climb_m_s": 0.2,
        "descent_m_s": 0.1,
        "resolution_m": 0.01,
    }
    with pytest.raises(ValueError, match=message):
        plan_heights(**{**args, **kwargs})
