"""The rate-limited floor of terrain following: analytic profiles, a continuous QP as the plain reference, and
the invariant that no feasible flight beats it."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from reefmap.eval.follow_floor import rate_limited_floor
from reefmap.planning.follow import FollowConfig, step_height

CFG = FollowConfig()  # 0.5 m clearance, climb 0.25 m/s, descent 0.1 m/s
DT = 0.2  # a frame's climb 50 mm and descent 20 mm: whole lattice steps


def _floor(top, start, scored=None, cfg=CFG):
    top = np.asarray(top, dtype=float)
    scored = np.ones(top.size, bool) if scored is None else scored
    return rate_limited_floor(top, np.full(top.size - 1, DT), start, scored, cfg)


def test_a_flat_floor_flown_at_the_target_has_no_error():
    floor = _floor(np.zeros(40), 0.5)
    assert floor.rms_clearance_error_m == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(floor.height_m, 0.5)


def test_starting_high_it_comes_down_at_the_descent_rate():
    floor = _floor(np.zeros(60), 1.0)
    expected = np.maximum(1.0 - 0.02 * np.arange(60), 0.5)
    np.testing.assert_allclose(floor.height_m, expected, atol=1e-9)
    assert floor.rms_clearance_error_m == pytest.approx(math.sqrt(np.mean((expected - 0.5) ** 2)), abs=1e-9)


def test_only_the_scored_frames_count():
    scored = np.arange(60) >= 25  # the descent from 1.0 m is over by frame 25
    assert _floor(np.zeros(60), 1.0, scored).rms_clearance_error_m == pytest.approx(0.0, abs=1e-12)


def test_it_matches_a_continuous_quadratic_programme():
    rng = np.random.default_rng(3)
    top = np.cumsum(rng.normal(0.0, 0.06, 14))
    start = top[0] + 0.7
    floor = _floor(top, start)

    def cost(z):
        return np.sum((z - top - CFG.clearance_m) ** 2)

    constraints = [
        {"type": "eq", "fun": lambda z: z[0] - start},
        {"type": "ineq", "fun": lambda z: CFG.max_climb_m_s * DT - np.diff(z)},
        {"type": "ineq", "fun": lambda z: np.diff(z) + CFG.max_descent_m_s * DT},
        {"type": "ineq", "fun": lambda z: z - top - 1e-6},
    ]
    reference = minimize(cost, np.maximum(top + 0.5, start), constraints=constraints, method="SLSQP", tol=1e-12)
    assert reference.success
    assert floor.rms_clearance_error_m == pytest.approx(math.sqrt(reference.fun / top.size), abs=2e-3)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.3, 1.5))
def test_no_collision_free_flight_at_the_rate_limits_beats_it(seed, start_above):
    rng = np.random.default_rng(seed)
    top = np.cumsum(rng.normal(0.0, 0.03, 50))
    start = top[0] + start_above
    floor = _floor(top, start)
    steps = np.diff(floor.height_m)
    assert np.all(steps <= CFG.max_climb_m_s * DT + 1e-9) and np.all(steps >= -CFG.max_descent_m_s * DT - 1e-9)
    assert floor.height_m[0] == pytest.approx(start) and np.all(floor.height_m > top)
    rms = math.sqrt(np.mean((floor.height_m - top - CFG.clearance_m) ** 2))
    assert floor.rms_clearance_error_m == pytest.approx(rms, abs=1e-9)
    # a follower that knows the terrain: the highest need of the next 8 frames, at the rate limits
    height, flown = start, []
    for k in range(top.size):
        flown.append(height)
        height = step_height(height, np.max(top[k + 1 : k + 9], initial=top[-1]) + CFG.clearance_m, DT, CFG)
    flown = np.array(flown)
    if np.all(flown > top):
        # within the lattice's millimetre
        assert floor.rms_clearance_error_m <= math.sqrt(np.mean((flown - top - CFG.clearance_m) ** 2)) + 1e-3


@pytest.mark.parametrize(
    ("top", "dt", "start", "scored", "match"),
    [
        ([0.0, np.nan], [DT], 1.0, [True, True], "terrain_top"),
        ([0.0, 0.0], [DT, DT], 1.0, [True, True], "dt"),
        ([0.0, 0.0], [0.0], 1.0, [True, True], "dt"),
        ([0.0, 0.0], [DT], 1.0, [False, False], "scored"),
        ([0.0, 0.0], [DT], -0.1, [True, True], "start"),
        ([0.0, 3.0], [DT], 0.5, [True, True], "no profile"),
    ],
)
def test_bad_input_is_named(top, dt, start, scored, match):
    with pytest.raises(ValueError, match=match):
        rate_limited_floor(top, dt, start, scored, CFG)


def test_a_lattice_coarser_than_a_step_is_refused():
    with pytest.raises(ValueError, match="resolution"):
        rate_limited_floor([0.0, 0.0], [DT], 1.0, [True, True], CFG, resolution_m=0.1)
