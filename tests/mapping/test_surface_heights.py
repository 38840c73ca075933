"""The raw layers' surface heights at points, with a steep face counted as uncertain."""

import numpy as np
import pytest

from reefmap.mapping.elevation_map import ElevationMap


def test_a_step_counts_in_the_variance_of_the_cells_beside_it():
    emap = ElevationMap((2.0, 2.0), 0.1)
    x, _ = emap.grid.cell_positions()
    emap.grid["elevation"][:] = np.where(x > 0.0, 0.5, 0.0)
    emap.grid["variance"][:] = 1e-4
    # a cell's own variance where its neighbours are level, plus the step's square beside the step
    h, var = emap.surface_heights(np.array([[0.45, 0.0], [0.05, 0.0], [-0.05, 0.0], [-0.45, 0.0]]))
    np.testing.assert_allclose(h, [0.5, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(var, [1e-4, 1e-4 + 0.25, 1e-4 + 0.25, 1e-4])


def test_off_the_window_or_unknown_is_nan():
    emap = ElevationMap((1.0, 1.0), 0.1)
    h, var = emap.surface_heights(np.array([[0.05, 0.05], [3.0, 0.0]]))
    assert np.isnan(h).all() and np.isnan(var).all()


def test_positions_of_another_shape_are_refused():
    with pytest.raises(ValueError):
        ElevationMap((1.0, 1.0), 0.1).surface_heights(np.zeros((3, 3)))
