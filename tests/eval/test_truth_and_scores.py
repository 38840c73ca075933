import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.eval.map_scores import experiment_scores, line_scores, relief_gain, score_map
from reefmap.eval.truth import anchor_world_from_map, truth_on_grid
from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.transform import Transform
from reefmap.mapping.grid import GridMap


def _sloped_truth(res=0.02):
    """Vertex heights of h = 0.1 x - 0.05 y + 0.3 on [-2, 6] x [-3, 3]."""
    xs = np.arange(-2.0, 6.0 + 1e-9, res)
    ys = np.arange(-3.0, 3.0 + 1e-9, res)
    return 0.1 * xs[:, None] - 0.05 * ys[None, :] + 0.3, np.array([-2.0, -3.0])


def test_truth_on_a_moved_grid_matches_the_plane():
    heights, origin = _sloped_truth()
    grid = GridMap((2.0, 1.0), 0.05, (1.3, 0.2), ["elevation"])
    grid.move((1.9, -0.4))  # a moved (wrapped) buffer: truth comes back in buffer order
    truth = truth_on_grid(grid, heights, 0.02, origin)
    x, y = grid.cell_positions()
    np.testing.assert_allclose(truth.height_m, 0.1 * x - 0.05 * y + 0.3, atol=1e-9)
    assert truth.visible.all()


def test_anchor_carries_translation_and_yaw_and_drops_roll_pitch():
    heights, origin = _sloped_truth()
    true_0 = Transform.from_ypr(0.2, 0.0, 0.0, [1.0, 0.5, 1.0])
    estimated_0 = Transform.from_ypr(0.05, 0.03, -0.02, [0.0, 0.0, 0.0])  # an estimate with its own origin
    anchor = anchor_world_from_map(true_0, estimated_0)
    yaw, pitch, roll = anchor.ypr_rad
    assert (pitch, roll) == (0.0, 0.0) and yaw == pytest.approx(0.15, abs=1e-3)
    np.testing.assert_allclose(anchor.translation_m, [1.0, 0.5, 1.0], atol=1e-12)
    grid = GridMap((1.0, 1.0), 0.05, (0.5, 0.0), ["elevation"])
    truth = truth_on_grid(grid, heights, 0.02, origin, world_from_map=anchor)
    x, y = grid.cell_positions()
    c, s = math.cos(yaw), math.sin(yaw)
    xw, yw = 1.0 + c * x - s * y, 0.5 + s * x + c * y
    np.testing.assert_allclose(truth.height_m, 0.1 * xw - 0.05 * yw + 0.3 - 1.0, atol=1e-9)
    tilted = Transform(matrix_from_ypr(0.0, 0.1, 0.0), np.zeros(3))
    with pytest.raises(ValueError, match="roll or pitch"):
        truth_on_grid(grid, heights, 0.02, origin, world_from_map=tilted)


def test_cells_outside_the_truth_and_unseen_cells():
    heights, origin = _sloped_truth()
    seen = np.zeros(heights.shape, dtype=bool)
    seen[: heights.shape[0] // 2] = True  # x < 2 m seen
    grid = GridMap((12.0, 1.0), 0.1, (2.0, 0.0), ["elevation"])  # x from -4 to 8: partly off the truth
    truth = truth_on_grid(grid, heights, 0.02, origin, seen)
    x, _ = grid.cell_positions()
    assert np.all(np.isnan(truth.height_m[(x < -2.0) | (x > 6.0)]))
    assert not truth.visible[x > 2.05].any() and truth.visible[(x > -1.9) & (x < 1.95)].all()
    with pytest.raises(ValueError, match="seen"):
        truth_on_grid(grid, heights, 0.02, origin, seen[:5])
    with pytest.raises(ValueError, match="resolution"):
        truth_on_grid(grid, heights, 0.0, origin)


def test_line_and_experiment_scores_by_hand():
    truth = np.zeros((4, 3))
    elevation = np.array([[0.1, np.nan, 0.0], [0.2, 0.0, 0.0], [np.nan, 0.0, -0.3], [0.0, 0.0, 0.0]])
    lower, upper = elevation - 0.15, elevation + 0.15
    y = np.broadcast_to(np.array([0.02, 0.0, -0.5]), (4, 3))
    line = line_scores(elevation, lower, upper, truth, np.isclose(y, 0.02))
    assert line == {"cells": 3, "max_abs_error_m": pytest.approx(0.2), "bounds_containment": pytest.approx(2 / 3)}
    scores = experiment_scores(elevation, lower, upper, truth, np.ones((4, 3), bool), y, 0.04, (0.0, -0.5, 2.0))
    # the transect (y = 0) takes the cells within half a cell (2 cm): columns y = 0.02 and 0.0
    assert scores["transect_cells"] == 6
    assert scores["transect_max_abs_error_m"] == pytest.approx(0.2)
    assert scores["cross_sections"]["y=-0.5"]["max_abs_error_m"] == pytest.approx(0.3)
    assert scores["cross_sections"]["y=2.0"]["cells"] == 0
    assert math.isnan(scores["transect_relief_gain"])  # a flat truth has no relief to reproduce
    assert scores["observed_cells"] == 10 and scores["coverage"] == pytest.approx(10 / 12)
    with pytest.raises(ValueError, match="y_m"):
        experiment_scores(elevation, lower, upper, truth, np.ones((4, 3), bool), y[:2], 0.04)


def test_relief_gain_on_a_sine_world():
    x = np.linspace(0.0, 12.0, 601)
    truth = 0.15 + 0.2 * np.sin(2 * np.pi * x / 3.1)
    assert relief_gain(truth, truth) == pytest.approx(1.0)
    assert relief_gain(truth + 0.4, truth) == pytest.approx(1.0)  # an offset is the error scores' business
    assert relief_gain(np.full_like(truth, truth.mean()), truth) == pytest.approx(0.0, abs=1e-12)
    assert relief_gain(0.1 + 0.3 * truth, truth) == pytest.approx(0.3)
    assert relief_gain(-truth, truth) == pytest.approx(-1.0)  # crests mapped as troughs
    # Half the crest height, with the unobserved cells (NaN) left out.
    half = 0.5 * truth
    half[::3] = np.nan
    assert relief_gain(half, truth) == pytest.approx(0.5)


def test_relief_gain_undefined_cases():
    assert math.isnan(relief_gain(np.array([0.1, 0.2]), np.array([0.0, 0.3])))  # under 3 cells
    assert math.isnan(relief_gain(np.array([0.1, 0.2, 0.3]), np.full(3, 0.7)))  # flat truth
    assert math.isnan(relief_gain(np.full(4, np.nan), np.arange(4.0)))
    with pytest.raises(ValueError, match="relief_gain"):
        relief_gain(np.zeros(3), np.zeros(4))


@settings(max_examples=50, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.floats(-3.0, 3.0),
    st.floats(-2.0, 2.0),
)
def test_relief_gain_recovers_the_slope_of_any_linear_map(seed, gain, offset):
    truth = np.random.default_rng(seed).normal(0.0, 0.2, 50)
    assert relief_gain(offset + gain * truth, truth) == pytest.approx(gain, abs=1e-9)


def test_useful_coverage_by_hand():
    """Useful: observed within 0.10 m of the truth with the truth inside the bounds, over the visible cells."""
    truth = np.zeros((2, 3))
    elevation = np.array([[0.05, 0.2, 0.0], [np.nan, -0.09, 0.02]])
    lower = np.array([[-0.1, -0.1, 0.01], [np.nan, -0.2, -0.1]])  # cell (0, 2): truth below its bounds
    upper = elevation + 0.3
    visible = np.array([[True, True, True], [True, True, False]])
    scores = score_map(elevation, lower, upper, truth, visible)
    # (0, 0) and (1, 1) are useful; (0, 1) is 0.2 off, (0, 2) does not contain the truth, (1, 2) is not visible
    assert scores.useful_coverage == pytest.approx(2 / 5)
    assert scores.coverage == pytest.approx(4 / 5)
    empty = score_map(np.full((2, 3), np.nan), lower, upper, truth, visible)
    assert empty.useful_coverage == 0.0 and empty.coverage == 0.0
