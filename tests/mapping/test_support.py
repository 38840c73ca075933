"""Confirmation of cells by support and by agreeing neighbours (`reefmap.mapping.support`)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.mapping.config import MapConfig
from reefmap.mapping.elevation_map import ElevationMap
from reefmap.mapping.support import confirmed_cells


def _reference(elevation, variance, support, scan, min_support, radius, sigmas):
    """The rule of the module docstring, cell by cell."""
    rows, cols = elevation.shape
    out = np.zeros((rows, cols), dtype=bool)
    valid = np.isfinite(elevation) & np.isfinite(variance)
    for i in range(rows):
        for j in range(cols):
            if not valid[i, j]:
                continue
            if support[i, j] >= min_support:
                out[i, j] = True
                continue
            for ii in range(rows):
                for jj in range(cols):
                    near = max(abs(ii - i), abs(jj - j)) <= radius and (ii, jj) != (i, j)
                    independent = scan[ii, jj] != scan[i, j] or support[ii, jj] >= min_support
                    if near and valid[ii, jj] and independent:
                        gap = abs(elevation[ii, jj] - elevation[i, j])
                        out[i, j] |= gap <= sigmas * math.sqrt(variance[i, j] + variance[ii, jj])
    return out


@settings(max_examples=60)
@given(st.integers(0, 10_000), st.integers(1, 3), st.integers(0, 2))
def test_kernel_matches_the_reference(seed, min_support, radius):
    rng = np.random.default_rng(seed)
    shape = (7, 6)
    elevation = rng.choice([0.0, 0.02, 0.3], shape) + rng.normal(0, 0.01, shape)
    elevation[rng.random(shape) < 0.3] = np.nan
    variance = rng.choice([1e-4, 1e-3, 1e-2], shape)
    support = np.where(np.isfinite(elevation), rng.integers(1, 4, shape), np.nan).astype(np.float64)
    scan = rng.integers(0, 3, shape)
    got = confirmed_cells(elevation, variance, support, scan, min_support, radius, 2.5)
    np.testing.assert_array_equal(got, _reference(elevation, variance, support, scan, min_support, radius, 2.5))


def _floor_with_a_false_cell():
    """A floor at 0 m measured by two interleaved frames (scans 1 and 2, one point a cell), with one cell of
    scan 1 at 0.5 m: each floor cell has a neighbour of the other scan, the false one only disagreeing ones."""
    elevation = np.zeros((6, 6))
    scan = np.where((np.add.outer(np.arange(6), np.arange(6)) % 2) == 0, 1, 2)
    elevation[2, 2] = 0.5
    return elevation, np.full((6, 6), 1e-3), np.ones((6, 6)), scan


def test_the_other_frame_confirms_the_floor_but_not_the_false_cell():
    elevation, variance, support, scan = _floor_with_a_false_cell()
    confirmed = confirmed_cells(elevation, variance, support, scan, 2, 1, 2.5)
    assert not confirmed[2, 2]
    expected = np.ones((6, 6), dtype=bool)
    expected[2, 2] = False
    np.testing.assert_array_equal(confirmed, expected)
    # without a radius nothing single-scan is confirmed; with support 1 everything is
    assert not confirmed_cells(elevation, variance, support, scan, 2, 0, 2.5).any()
    assert confirmed_cells(elevation, variance, support, scan, 1, 0, 2.5).all()


def test_cells_of_one_scan_do_not_confirm_each_other():
    elevation = np.zeros((4, 4))
    ones = np.ones((4, 4))
    assert not confirmed_cells(elevation, ones * 1e-3, ones, np.zeros((4, 4), dtype=np.int64), 2, 2, 2.5).any()


def test_the_map_leaves_out_the_false_cell_wherever_its_window_lies():
    """Two frames' points on a floor, one false point: the fused map drops exactly that cell, before and after
    the window moves (the test runs on the spatial order, the buffer wraps)."""
    cfg = MapConfig(length_m=(0.4, 0.4), resolution_m=0.02, min_support_scans=2, support_radius_cells=1)
    for position in [(0.0, 0.0), (0.13, -0.07)]:
        emap = ElevationMap(config=cfg)
        emap.move(position)
        x0, y0 = emap.grid.position_m  # the window snaps to whole cells: points at cell centres
        cells = [(x0 + 0.02 * i - 0.09, y0 + 0.02 * j - 0.09) for i in range(10) for j in range(10)]
        first = [(x, y, 0.5 if k == 44 else 0.0) for k, (x, y) in enumerate(cells) if k % 2 == 0]
        second = [(x, y, 0.0) for k, (x, y) in enumerate(cells) if k % 2 == 1]
        emap.add(np.array(first), np.full(len(first), 1e-4))
        emap.add(np.array(second), np.full(len(second), 1e-4))
        fused = emap.fused()
        shown = np.isfinite(fused["elevation"])
        assert np.count_nonzero(shown) == 99
        false_cell = emap.grid.index_from_position(cells[44][:2])
        assert not shown[false_cell]
        assert np.nanmax(np.abs(fused["elevation"])) < 1e-9


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"min_support_scans": 0}, "min_support"), ({"radius_cells": -1}, "radius"), ({"sigmas": 0.0}, "sigmas")],
)
def test_bad_arguments_are_refused(kwargs, match):
    args = {"min_support_scans": 2, "radius_cells": 1, "sigmas": 2.5, **kwargs}
    ones = np.ones((3, 3))
    with pytest.raises(ValueError, match="confirmed_cells"):
        confirmed_cells(ones, ones, ones, np.zeros((3, 3), dtype=np.int64), **args)


def test_arrays_of_different_shapes_are_refused():
    with pytest.raises(ValueError, match="four"):
        confirmed_cells(np.ones((3, 3)), np.ones((3, 2)), np.ones((3, 3)), np.zeros((3, 3), dtype=np.int64), 2, 1, 2.5)


@pytest.mark.parametrize("value", [-1, 1.0, True])
def test_support_radius_must_be_a_non_negative_integer(value):
    with pytest.raises(ValueError, match="support_radius_cells"):
        MapConfig(support_radius_cells=value)
