"""Clearance of a path above the map: analytic maps, the keep-out layer against a plain loop, and the path
clearance agreeing with it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from reefmap.mapping.grid import GridMap
from reefmap.planning.clearance import (
    blocked_path_clearance,
    keep_out,
    map_keep_out,
    map_path_clearance,
    path_clearance,
)

RES = 0.1


def _axes(rows: int, cols: int):
    # rows run from +x to -x, columns from +y to -y, as a GridMap's unwrapped layers
    return (rows / 2 - 0.5 - np.arange(rows)) * RES, (cols / 2 - 0.5 - np.arange(cols)) * RES


def test_a_flat_map_gives_the_height_above_its_upper_bound():
    upper = np.full((20, 10), 0.1)
    x, y = _axes(20, 10)
    path = np.column_stack([np.linspace(-0.8, 0.8, 9), np.zeros(9), np.full(9, 0.5)])
    result = path_clearance(upper, x, y, RES, path, 0.2)
    np.testing.assert_allclose(result.clearance_m, 0.4)
    assert result.known.all() and result.min_clearance_m == pytest.approx(0.4)
    np.testing.assert_allclose(result.known_fraction, 1.0)
    assert result.unknown_fraction == 0.0


def test_a_tall_cell_counts_only_within_the_radius():
    upper = np.full((20, 10), 0.1)
    x, y = _axes(20, 10)
    upper[5, 5] = 0.3  # the cell centred at (x[5], y[5]) = (0.45, -0.05)
    waypoint = np.array([[x[5] + 0.3, y[5], 0.5]])
    # the cell's square reaches 0.05 m towards the waypoint: 0.25 m away
    assert path_clearance(upper, x, y, RES, waypoint, 0.26).clearance_m[0] == pytest.approx(0.2)
    assert path_clearance(upper, x, y, RES, waypoint, 0.24).clearance_m[0] == pytest.approx(0.4)
    # radius 0: the cell under the waypoint alone
    above = np.array([[x[5], y[5], 0.5]])
    assert path_clearance(upper, x, y, RES, above, 0.0).clearance_m[0] == pytest.approx(0.2)


def test_unobserved_cells_and_places_off_the_map_are_unknown():
    upper = np.full((20, 10), np.nan)
    upper[:10] = 0.0  # the +x half observed
    x, y = _axes(20, 10)
    path = np.array([[0.5, 0.0, 0.3], [-0.5, 0.0, 0.3], [5.0, 0.0, 0.3], [0.0, 0.0, 0.3]])
    result = path_clearance(upper, x, y, RES, path, 0.15)
    assert result.known.tolist() == [True, False, False, True]
    assert np.isnan(result.clearance_m[1]) and np.isnan(result.clearance_m[2])
    assert result.unknown_fraction == pytest.approx(0.5)
    # on the edge of the observed half, half of the disc is seen
    assert 0.3 < result.known_fraction[3] < 0.7
    assert result.min_clearance_m == pytest.approx(0.3)
    nothing = path_clearance(np.full((20, 10), np.nan), x, y, RES, path, 0.15)
    assert nothing.min_clearance_m is None and nothing.unknown_fraction == 1.0


def _keep_out_loop(upper, radius):
    rows, cols = upper.shape
    out = np.full(upper.shape, np.nan)
    for i in range(rows):
        for j in range(cols):
            best = -np.inf
            for a in range(rows):
                for b in range(cols):
                    gx = max(abs(a - i) * RES - RES / 2, 0.0)
                    gy = max(abs(b - j) * RES - RES / 2, 0.0)
                    # a cell just touching the disc counts (keep_out's documented tolerance, 1e-9 of a cell):
                    # at a radius of whole half-cells the gap's rounding decides otherwise
                    reach = radius + 1e-9 * RES
                    if gx * gx + gy * gy <= reach * reach and np.isfinite(upper[a, b]):
                        best = max(best, upper[a, b])
            if np.isfinite(best):
                out[i, j] = best
    return out


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), radius=st.floats(0.0, 0.35), holes=st.floats(0.0, 0.9))
@example(seed=0, radius=0.25, holes=0.0)
@example(seed=0, radius=0.35, holes=0.0)
def test_the_keep_out_layer_is_the_plain_loop_and_the_path_clearance_agrees(seed, radius, holes):
    rng = np.random.default_rng(seed)
    upper = rng.normal(0.0, 0.2, (9, 7))
    upper[rng.random(upper.shape) < holes] = np.nan
    expected = _keep_out_loop(upper, radius)
    got = keep_out(upper, RES, radius)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
    np.testing.assert_allclose(got[np.isfinite(got)], expected[np.isfinite(expected)])
    # a waypoint over a cell centre clears it by its height minus the keep-out there
    x, y = _axes(9, 7)
    i, j = rng.integers(0, 9), rng.integers(0, 7)
    result = path_clearance(upper, x, y, RES, [[x[i], y[j], 1.0]], radius)
    if np.isnan(expected[i, j]):
        assert not result.known[0]
    else:
        assert result.clearance_m[0] == pytest.approx(1.0 - expected[i, j])


def _path_clearance_loop(upper, x, y, path, radius):
    # the plain reference: every waypoint against every cell
    highest, fraction = np.full(len(path), np.nan), np.zeros(len(path))
    reach = radius + 1e-9 * RES
    for k, (px, py, _) in enumerate(path):
        values = [
            upper[a, b]
            for a in range(len(x))
            for b in range(len(y))
            if max(abs(x[a] - px) - RES / 2, 0.0) ** 2 + max(abs(y[b] - py) - RES / 2, 0.0) ** 2 <= reach * reach
        ]
        finite = [v for v in values if np.isfinite(v)]
        fraction[k] = len(finite) / len(values) if values else 0.0
        highest[k] = max(finite) if finite else np.nan
    return highest, fraction


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), radius=st.floats(0.0, 0.35), holes=st.floats(0.0, 0.9))
@example(seed=1, radius=0.25, holes=0.0)
def test_the_path_clearance_is_the_plain_loop_anywhere_on_and_off_the_map(seed, radius, holes):
    rng = np.random.default_rng(seed)
    upper = rng.normal(0.0, 0.2, (9, 7))
    upper[rng.random(upper.shape) < holes] = np.nan
    x, y = _axes(9, 7)
    # waypoints anywhere, some on cell boundaries, some off the map
    path = np.column_stack([rng.uniform(-0.7, 0.7, 30), rng.uniform(-0.55, 0.55, 30), np.ones(30)])
    path[:5, :2] = np.round(path[:5, :2] / (RES / 2)) * (RES / 2)
    result = path_clearance(upper, x, y, RES, path, radius)
    highest, fraction = _path_clearance_loop(upper, x, y, path, radius)
    np.testing.assert_array_equal(result.known, np.isfinite(highest))
    np.testing.assert_allclose(result.highest_m[result.known], highest[np.isfinite(highest)])
    np.testing.assert_allclose(result.known_fraction, fraction)
    np.testing.assert_allclose(result.clearance_m[result.known], 1.0 - highest[np.isfinite(highest)])


def test_a_fused_map_in_buffer_order_gives_the_same_clearance():
    grid = GridMap((2.0, 1.0), RES, (0.3, 0.0), ["elevation", "upper_bound"])
    grid.move((0.75, 0.25))  # a scrolled map: its buffer wraps
    x, y = grid.cell_positions()
    grid["upper_bound"][...] = 0.1 * x + 0.05 * y
    path = np.array([[0.5, 0.1, 1.0], [1.2, 0.5, 1.0], [9.0, 0.0, 1.0]])
    result = map_path_clearance(grid, path, 0.0)
    expected = 1.0 - (0.1 * path[:2, 0] + 0.05 * path[:2, 1])
    # radius 0: the cell under the waypoint, within half a cell of it
    np.testing.assert_allclose(result.clearance_m[:2], expected, atol=0.15 * RES / 2 + 1e-9)
    assert result.known.tolist() == [True, True, False]
    dilated = map_keep_out(grid, 0.0)
    np.testing.assert_allclose(dilated, grid["upper_bound"])


def test_bad_input_is_one_clear_line():
    upper = np.zeros((4, 3))
    x, y = _axes(4, 3)
    with pytest.raises(ValueError, match=r"path: expected \(N, 3\) waypoints"):
        path_clearance(upper, x, y, RES, np.zeros((3, 2)), 0.1)
    with pytest.raises(ValueError, match="path: holds NaN"):
        path_clearance(upper, x, y, RES, [[0.0, np.nan, 1.0]], 0.1)
    with pytest.raises(ValueError, match="radius: must be a finite number >= 0"):
        path_clearance(upper, x, y, RES, [[0.0, 0.0, 1.0]], -0.1)
    with pytest.raises(ValueError, match="radius: must be a finite number >= 0"):
        keep_out(upper, RES, float("nan"))
    with pytest.raises(ValueError, match=r"upper bound: expected \(4, 2\) cells"):
        path_clearance(upper, x, y[:2], RES, [[0.0, 0.0, 1.0]], 0.1)
    with pytest.raises(ValueError, match="upper bound: holds infinite"):
        keep_out(np.full((2, 2), np.inf), RES, 0.1)
    with pytest.raises(ValueError, match="has no 'upper_bound' layer"):
        map_path_clearance(GridMap((1.0, 1.0), RES, (0.0, 0.0), ["elevation"]), [[0.0, 0.0, 1.0]], 0.1)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.07, 0.3]), st.sampled_from([0.15, 0.5, 3.0]))
def test_the_clearance_part_by_part_is_the_clearance_on_the_whole_map(seed, radius, chunk_m):
    rng = np.random.default_rng(seed)
    grid = GridMap((3.0, 2.0), RES, (0.5, 0.2), ["elevation", "upper_bound"])
    grid.move((0.9, 0.1))
    grid["upper_bound"][...] = np.where(rng.random(grid.size) < 0.3, np.nan, rng.uniform(-0.2, 0.2, grid.size))
    path = np.column_stack([rng.uniform(-1.5, 3.0, 30), rng.uniform(-1.5, 1.8, 30), rng.uniform(0.0, 1.0, 30)])
    path = path[np.argsort(path[:, 0])]  # a path that goes somewhere, partly off the map

    upper = grid.unwrapped("upper_bound")
    x_rows, y_cols = (grid.unwrap(a) for a in grid.cell_positions())
    x_rows, y_cols = x_rows[:, 0], y_cols[0]

    def around(xy, margin):
        """The map's cells within the margin (and a cell) of the points, cut out as a grid of their own."""
        rows = np.flatnonzero(np.abs(x_rows - np.clip(x_rows, xy[:, 0].min(), xy[:, 0].max())) <= margin + RES)
        cols = np.flatnonzero(np.abs(y_cols - np.clip(y_cols, xy[:, 1].min(), xy[:, 1].max())) <= margin + RES)
        if not (rows.size and cols.size):
            return None
        centre = (x_rows[rows].mean(), y_cols[cols].mean())
        part = GridMap((rows.size * RES, cols.size * RES), RES, centre, ["upper_bound"])
        part["upper_bound"][...] = upper[rows[0] : rows[-1] + 1, cols[0] : cols[-1] + 1]
        return part

    whole = map_path_clearance(grid, path, radius)
    parts = blocked_path_clearance(path, radius, around, chunk_m=chunk_m)
    for name in ("clearance_m", "known", "known_fraction", "highest_m"):
        np.testing.assert_allclose(getattr(parts, name), getattr(whole, name), atol=1e-12, err_msg=name)


def test_the_clearance_part_by_part_checks_its_input():
    with pytest.raises(ValueError, match="chunk_m: must be finite and > 0"):
        blocked_path_clearance(np.zeros((2, 3)), 0.1, lambda xy, m: None, chunk_m=0.0)
    with pytest.raises(ValueError, match="radius: must be a finite number >= 0"):
        blocked_path_clearance(np.zeros((2, 3)), -1.0, lambda xy, m: None)
    with pytest.raises(ValueError, match="path: holds NaN"):
        blocked_path_clearance([[0.0, np.nan, 0.0]], 0.1, lambda xy, m: None)
    empty = blocked_path_clearance(np.zeros((0, 3)), 0.1, lambda xy, m: None)
    assert len(empty.known) == 0 and empty.unknown_fraction == 0.0
    off = blocked_path_clearance(np.zeros((3, 3)), 0.1, lambda xy, m: None)
    assert not off.known.any() and off.min_clearance_m is None
