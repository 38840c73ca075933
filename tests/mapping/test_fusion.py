import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from reefmap.mapping.config import MapConfig
from reefmap.mapping.elevation_map import ElevationMap
from reefmap.mapping.fusion import _quantile_select, ellipse_stencil, fuse_layers, weighted_quantile
from tests.mapping.reference import reference_fuse

finite = st.floats(-100, 100, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 10, allow_nan=False, allow_infinity=False)
quantile = st.floats(-0.5, 1.5, allow_nan=False)


def test_weighted_quantile_hand_computed():
    # distinct values 1, 2, 3 with equal weights sit at 0, 0.5, 1
    assert weighted_quantile([3, 1, 2], [1, 1, 1], 0.25) == pytest.approx(1.5)
    assert weighted_quantile([1, 2, 3], [1, 1, 1], 0.5) == pytest.approx(2.0)
    # the first value's weight drops out: weights (5, 1, 3) give positions 0, 1/4, 1
    assert weighted_quantile([1, 2, 3], [5, 1, 3], 0.25) == pytest.approx(2.0)
    assert weighted_quantile([1, 2, 3], [5, 1, 3], 0.625) == pytest.approx(2.5)
    # equal values merge with summed weight: (1, 2, 2, 3) weights (1, 1, 1, 2) -> 1@0, 2@0.5, 3@1
    assert weighted_quantile([2, 1, 2, 3], [1, 1, 1, 2], 0.5) == pytest.approx(2.0)
    assert weighted_quantile([2, 1, 2, 3], [1, 1, 1, 2], 0.75) == pytest.approx(2.5)
    assert weighted_quantile([4.0, 4.0], [1, 3], 0.3) == 4.0
    assert weighted_quantile([1, 2], [1, 1], -1.0) == 1.0
    assert weighted_quantile([1, 2], [1, 1], 7.0) == 2.0


@pytest.mark.parametrize(
    ("values", "weights", "match"),
    [
        ([], [], "no values"),
        ([1.0], [0.0], "no values"),
        ([1, 2], [1], "shape"),
        ([1, np.nan], [1, 1], "finite"),
        ([1, 2], [1, -1], "non-negative"),
    ],
)
def test_weighted_quantile_errors(values, weights, match):
    with pytest.raises(ValueError, match=match):
        weighted_quantile(values, weights, 0.5)


@given(st.lists(st.tuples(finite, positive), min_size=1, max_size=30), quantile, quantile)
def test_weighted_quantile_properties(pairs, q1, q2):
    values = np.array([p[0] for p in pairs])
    weights = np.array([p[1] for p in pairs])
    a, b = sorted((q1, q2))
    qa, qb = weighted_quantile(values, weights, a), weighted_quantile(values, weights, b)
    assert values.min() - 1e-9 <= qa <= qb + 1e-9 <= values.max() + 2e-9
    assert weighted_quantile(values, weights * 3.7, a) == pytest.approx(qa, abs=1e-9)
    assert weighted_quantile(values, weights, 0.0) == values.min()
    assert weighted_quantile(values, weights, 1.0) == values.max()
    # duplicating an entry with half weights each changes nothing (equal values merge)
    dup_v = np.concatenate([values, values[:1]])
    dup_w = np.concatenate([weights, weights[:1]]) * np.r_[np.ones(len(weights)), 1.0]
    dup_w[0] /= 2
    dup_w[-1] /= 2
    assert weighted_quantile(dup_v, dup_w, a) == pytest.approx(qa, abs=1e-9)


@given(
    st.lists(st.tuples(st.integers(-5, 5).map(float), positive), min_size=1, max_size=25),
    st.floats(0.0, 1.0, allow_nan=False),
)
def test_selection_kernel_matches_sorting_quantile(pairs, q):
    """Ties are frequent with integer values: the selection must merge them exactly as the CDF does."""
    values = np.array([p[0] for p in pairs])
    weights = np.array([p[1] for p in pairs])
    fast = _quantile_select(values, weights, len(values), q)
    assert fast == pytest.approx(weighted_quantile(values, weights, q), abs=1e-9)


def test_stencil_isotropic_cases():
    d_row, d_col, w = ellipse_stencil(1e-4, 1e-4, 0.0, 0.02, 2.486, 2.4e-7, 250, 250)
    assert len(d_row) == 9  # 1 cm std: semi-axis 2.486 cm + 1 cm reaches the 8 neighbours
    centre = w[(d_row == 0) & (d_col == 0)][0]
    assert centre == pytest.approx(0.6826894921370859**2, rel=1e-9)  # half a cell is one std
    d_row, _, _ = ellipse_stencil(4e-4, 4e-4, 0.0, 0.02, 2.486, 2.4e-7, 250, 250)
    assert len(d_row) == 25  # 2 cm std: radius 2.99 cells holds the 5x5 block, not (3, 0)


def _random_layers(rng, shape=(23, 19), valid_share=0.8):
    elevation = rng.normal(0, 0.2, shape)
    # ties across cells exercise the merging of equal values
    elevation[rng.random(shape) < 0.2] = 0.05
    variance = rng.uniform(1e-5, 4e-3, shape)
    hvar_x = rng.uniform(1e-4, 3e-3, shape)
    hvar_y = rng.uniform(1e-4, 3e-3, shape)
    hvar_xy = rng.uniform(-0.9, 0.9, shape) * np.sqrt(hvar_x * hvar_y)
    # blocks of equal covariance exercise the stencil cache
    hvar_x[:, :5], hvar_y[:, :5], hvar_xy[:, :5] = 4e-4, 4e-4, 0.0
    invalid = rng.random(shape) > valid_share
    elevation[invalid] = np.nan
    variance[invalid & (rng.random(shape) < 0.5)] = np.nan
    return elevation, variance, hvar_x, hvar_y, hvar_xy


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fast_fusion_matches_reference(seed):
    rng = np.random.default_rng(seed)
    cfg = MapConfig()
    layers = _random_layers(rng)
    fast = fuse_layers(*layers, 0.02)
    slow = reference_fuse(*layers, 0.02, cfg)
    for got, expected in zip(fast, slow, strict=True):
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
        np.testing.assert_allclose(got, expected, atol=1e-9, rtol=0)


@pytest.mark.parametrize(
    "overrides",
    [
        {"fusion_lower_quantile": 0.0, "fusion_upper_quantile": 1.0},
        {"fusion_lower_quantile": 0.3, "fusion_upper_quantile": 0.6},  # the general selection path
        {"fusion_lower_quantile": 0.5, "fusion_upper_quantile": 0.5},
        {"fusion_bound_sigmas": 0.0},  # low == high == h: many ties
    ],
)
def test_fast_fusion_matches_reference_for_other_parameters(overrides):
    rng = np.random.default_rng(7)
    cfg = MapConfig(**overrides)
    layers = _random_layers(rng, (15, 17))
    kwargs = {
        "bound_sigmas": cfg.fusion_bound_sigmas,
        "lower_quantile": cfg.fusion_lower_quantile,
        "upper_quantile": cfg.fusion_upper_quantile,
    }
    fast = fuse_layers(*layers, 0.02, **kwargs)
    slow = reference_fuse(*layers, 0.02, cfg)
    for got, expected in zip(fast, slow, strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-9, rtol=0, equal_nan=True)


def test_ellipse_larger_than_the_map_matches_reference(rng):
    """A horizontal std of 30 cm on a 16 x 12 cm map: every valid cell sees every other one."""
    layers = list(_random_layers(rng, (8, 6)))
    layers[2][...] = 0.09
    layers[3][...] = 0.04
    layers[4][...] = 0.01
    fast = fuse_layers(*layers, 0.02)
    slow = reference_fuse(*layers, 0.02, MapConfig())
    for got, expected in zip(fast, slow, strict=True):
        np.testing.assert_allclose(got, expected, atol=1e-9, rtol=0, equal_nan=True)


def test_fused_bounds_bracket_elevation_and_invalid_stays_nan(rng):
    layers = _random_layers(rng, (40, 40), valid_share=0.6)
    elevation, lower, upper = fuse_layers(*layers, 0.02)
    valid = np.isfinite(layers[0]) & np.isfinite(layers[1])
    np.testing.assert_array_equal(np.isfinite(elevation), valid)
    assert np.all(lower[valid] <= elevation[valid]) and np.all(elevation[valid] <= upper[valid])


def test_single_cell_bounds_are_two_sigma():
    emap = ElevationMap((0.2, 0.2), 0.02)
    emap.add(np.array([[0.0, 0.0, 0.5]]), np.array([0.01]))
    fused = emap.fused()
    index = emap.grid.index_from_position((0.0, 0.0))
    assert fused["elevation"][index] == pytest.approx(0.5)
    assert fused["lower_bound"][index] == pytest.approx(0.5 - 2 * 0.1)
    assert fused["upper_bound"][index] == pytest.approx(0.5 + 2 * 0.1)
    assert np.count_nonzero(np.isfinite(fused["elevation"])) == 1


def test_fused_respects_circular_buffer(rng):
    """Fusing the ring buffers of a moved map equals fusing its unwrapped layers."""
    emap = ElevationMap((1.0, 0.8), 0.02)
    points = np.column_stack([rng.uniform(-0.5, 0.5, 3000), rng.uniform(-0.4, 0.4, 3000), rng.normal(0, 0.1, 3000)])
    emap.add(points, np.full(3000, 1e-3))
    emap.move((0.31, -0.17))
    emap.add(points + [0.31, -0.17, 0.0], np.full(3000, 1e-3))
    fused = emap.fused()
    g = emap.grid
    direct = fuse_layers(
        *(
            g.unwrapped(n)
            for n in (
                "elevation",
                "variance",
                "horizontal_variance_x",
                "horizontal_variance_y",
                "horizontal_variance_xy",
            )
        ),
        0.02,
    )
    np.testing.assert_allclose(fused.unwrapped("elevation"), direct[0], atol=0, equal_nan=True)
    np.testing.assert_allclose(fused.unwrapped("upper_bound"), direct[2], atol=0, equal_nan=True)
    assert fused.start_index == g.start_index
