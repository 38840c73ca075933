import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from reefmap.mapping.grid import GridMap


def _grid(**kwargs):
    return GridMap(**{"length_m": (1.0, 0.6), "resolution_m": 0.1, "layers": ("elevation", "variance"), **kwargs})


def test_size_is_rounded_to_whole_cells():
    g = GridMap((5.0, 5.0), 0.02)
    assert g.size == (250, 250)
    assert GridMap((1.03, 0.99), 0.1).size == (10, 10)
    assert g.length_m == pytest.approx((5.0, 5.0))


def test_cell_zero_is_the_plus_x_plus_y_corner():
    g = _grid(position_m=(2.0, -1.0))
    np.testing.assert_allclose(g.position_from_index((0, 0)), [2.0 + 0.45, -1.0 + 0.25])
    np.testing.assert_allclose(g.position_from_index((9, 5)), [2.0 - 0.45, -1.0 - 0.25])
    # rows grow toward -x, columns toward -y
    assert g.index_from_position((2.3, -1.0 + 0.05)) == (2, 2)
    assert g.index_from_position((2.49, -0.76)) == (0, 0)


def test_outside_positions_raise():
    g = _grid()
    with pytest.raises(ValueError, match="outside"):
        g.index_from_position((0.6, 0.0))
    with pytest.raises(ValueError, match="outside"):
        g.index_from_position((0.0, -0.31))
    with pytest.raises(ValueError, match="finite"):
        g.index_from_position((np.nan, 0.0))
    with pytest.raises(ValueError, match="outside the buffer"):
        g.position_from_index((10, 0))
    assert not g.is_inside((0.0, 0.3 + 1e-9))


@given(st.floats(-0.499, 0.499), st.floats(-0.299, 0.299), st.integers(-30, 30), st.integers(-30, 30))
def test_index_position_round_trip_after_moves(x, y, move_rows, move_cols):
    g = _grid()
    g.move((move_rows * 0.1, move_cols * 0.1))
    p = g.position_m + (x, y)
    index = g.index_from_position(p)
    centre = g.position_from_index(index)
    assert np.all(np.abs(centre - p) <= 0.05 + 1e-9)
    assert g.index_from_position(centre) == index


@given(
    st.lists(
        st.tuples(st.floats(-0.8, 0.8) | st.sampled_from([np.nan, np.inf, -np.inf]), st.floats(-0.5, 0.5)),
        min_size=1,
        max_size=40,
    ),
    st.integers(-30, 30),
    st.integers(-30, 30),
)
def test_compiled_buffer_indices_are_the_numpy_ones(offsets, move_rows, move_cols):
    """`buffer_indices` (one numba pass) against its slow reference, `unwrapped_indices` then
    `buffer_from_unwrapped`: the same inside mask, the same cell for every inside point, cell edges and
    non-finite coordinates included, after moves that wrap the buffer."""
    g = _grid()
    g.move((move_rows * 0.1 + 0.03, move_cols * 0.1 - 0.02))
    points = g.position_m + np.asarray(offsets, dtype=np.float64)
    # exact cell edges of the moved window too
    edges = g.position_m + np.array([[0.5, 0.3], [-0.5, -0.3], [0.4, 0.0], [0.0, -0.2]])
    points = np.vstack([points, edges])
    buffer_idx, inside = g.buffer_indices(points)
    unwrapped, inside_ref = g.unwrapped_indices(points)
    np.testing.assert_array_equal(inside, inside_ref)
    np.testing.assert_array_equal(buffer_idx[inside], g.buffer_from_unwrapped(unwrapped[inside_ref]))
    assert np.all((buffer_idx >= 0) & (buffer_idx < np.asarray(g.size)))
    with pytest.raises(ValueError, match="N, 2"):
        g.buffer_indices(np.zeros((3, 3)))


def test_layers_and_validity():
    g = _grid(basic_layers=("elevation",))
    g["elevation"][3, 2] = 1.0
    assert g.is_valid((3, 2)) and not g.is_valid((0, 0))
    assert g.valid_mask().sum() == 1
    with pytest.raises(KeyError, match="unknown layer"):
        g["height"]
    g.add_layer("time", 0.0)
    assert "time" in g and g["time"].sum() == 0.0
    with pytest.raises(ValueError, match="exists"):
        g.add_layer("time")
    with pytest.raises(ValueError, match="basic_layers"):
        _grid(basic_layers=("nope",))


def _fill_with_positions(g):
    x, y = g.cell_positions()
    g["elevation"][...] = x * 100 + y  # a unique value per map-frame position


def test_move_keeps_data_fixed_in_the_map_frame_without_copying():
    g = _grid()
    _fill_with_positions(g)
    buffer = g["elevation"]
    regions = g.move((0.32, -0.18))
    assert g["elevation"] is buffer  # same memory: no copy
    np.testing.assert_allclose(g.position_m, [0.3, -0.2])
    assert g.start_index == (7, 2)
    x, y = g.cell_positions()
    kept = np.isfinite(g["elevation"])
    np.testing.assert_allclose(g["elevation"][kept], (x * 100 + y)[kept])
    # the cleared regions are exactly the cells that came into view
    cleared = np.zeros(g.size, dtype=bool)
    for region in regions:
        cleared[region.slices] = True
    np.testing.assert_array_equal(cleared, ~kept)
    assert np.count_nonzero(cleared) == 10 * 6 - 7 * 4


def test_move_and_move_back_keeps_the_overlap():
    g = _grid()
    _fill_with_positions(g)
    original = g["elevation"].copy()
    g.move((-0.2, 0.1))
    g.move((0.0, 0.0))
    assert g.start_index == (0, 0)
    overlap = np.isfinite(g["elevation"])
    assert overlap.sum() == 8 * 5
    np.testing.assert_array_equal(g["elevation"][overlap], original[overlap])


def test_large_move_clears_everything_and_small_move_nothing():
    g = _grid()
    _fill_with_positions(g)
    assert g.move((0.04, 0.0)) == []
    regions = g.move((5.0, 5.0))
    assert np.all(np.isnan(g["elevation"]))
    assert sum(r.size[0] * r.size[1] for r in regions) == 60


def test_unwrapped_view_is_position_ordered():
    g = _grid()
    g.move((0.3, 0.2))
    _fill_with_positions(g)
    unwrapped = g.unwrapped("elevation")
    x = g.position_m[0] + 0.45 - 0.1 * np.arange(10)
    y = g.position_m[1] + 0.25 - 0.1 * np.arange(6)
    np.testing.assert_allclose(unwrapped, x[:, None] * 100 + y[None, :])


@given(
    st.floats(-3.0, 3.0, allow_nan=False),
    st.floats(-3.0, 3.0, allow_nan=False),
    st.sampled_from([np.int64, np.bool_, np.float32]),
)
def test_wrap_undoes_unwrap_and_unwrap_orders_any_array_as_the_layers(x_m, y_m, dtype):
    g = _grid()
    g.move((x_m, y_m))
    _fill_with_positions(g)
    cells = (g["elevation"] * 7).astype(dtype)
    np.testing.assert_array_equal(g.unwrap(cells), (g.unwrapped("elevation") * 7).astype(dtype))
    np.testing.assert_array_equal(g.wrap(g.unwrap(cells)), cells)
    stacked = np.stack([g["elevation"], g["variance"]], axis=-1)  # trailing axes ride along
    np.testing.assert_array_equal(g.unwrap(stacked)[..., 0], g.unwrapped("elevation"))
    with pytest.raises(ValueError, match=r"unwrap: expected an array of the grid's \(10, 6\) cells"):
        g.unwrap(np.zeros((6, 10)))
    with pytest.raises(ValueError, match="wrap: expected"):
        g.wrap(np.zeros(60))


def test_constructor_errors():
    with pytest.raises(ValueError, match="resolution"):
        GridMap((1, 1), 0.0)
    with pytest.raises(ValueError, match="length"):
        GridMap((1, -1), 0.1)
    with pytest.raises(ValueError, match="layers"):
        GridMap((1, 1), 0.1, layers=("a", "a"))


@given(st.lists(st.tuples(st.integers(-14, 14), st.integers(-9, 9)), min_size=1, max_size=8))
def test_the_lattice_indices_stay_fixed_in_the_map_frame_and_leaving_mask_is_what_move_clears(steps):
    g = _grid(position_m=(0.3, -0.2))
    corner = g.first_corner_m
    for dx, dy in steps:
        target = g.position_m + 0.1 * np.array([dx, dy])
        g["elevation"][...] = 1.0
        leaving = g.leaving_mask(target)
        g.move(target)
        np.testing.assert_array_equal(leaving, np.isnan(g["elevation"]))
        # the position follows from the whole cells moved, so it carries no rounding from the steps before
        np.testing.assert_array_equal(g.position_m, np.array([0.3, -0.2]) + np.array(g.offset_cells) * 0.1)
        rows, cols = g.global_indices()
        x, y = g.cell_axes()
        np.testing.assert_allclose(x, corner[0] - (rows + 0.5) * 0.1, atol=1e-12)
        np.testing.assert_allclose(y, corner[1] - (cols + 0.5) * 0.1, atol=1e-12)


def test_a_grid_moved_fifty_thousand_cells_keeps_its_position_exact():
    g = GridMap((5.0, 5.0), 0.02)
    for _ in range(50_000):
        g.move(g.position_m + (0.02, 0.0))
    assert g.offset_cells == (50_000, 0)
    assert g.position_m[0] == 50_000 * 0.02
