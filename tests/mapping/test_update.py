import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from reefmap.mapping.config import MapConfig
from reefmap.mapping.elevation_map import RAW_LAYERS, ElevationMap
from tests.mapping.reference import reference_add


def _cell_points(emap, xy, heights):
    return np.column_stack([np.broadcast_to(xy, (len(heights), 2)), heights])


def test_n_equal_measurements_give_variance_over_n():
    emap = ElevationMap((0.2, 0.2), 0.02)
    sigma2 = 4e-4
    for _ in range(10):
        emap.add(np.array([[0.01, 0.01, 0.3]]), np.array([sigma2]))
    index = emap.grid.index_from_position((0.01, 0.01))
    assert emap.grid["elevation"][index] == pytest.approx(0.3)
    assert emap.grid["variance"][index] == pytest.approx(sigma2 / 10)
    # the same ten in one call behave the same
    other = ElevationMap((0.2, 0.2), 0.02)
    other.add(np.tile([[0.01, 0.01, 0.3]], (10, 1)), np.full(10, sigma2))
    assert other.grid["variance"][index] == pytest.approx(sigma2 / 10)


def test_kalman_fusion_of_two_values():
    emap = ElevationMap((0.2, 0.2), 0.02)
    emap.add(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.02]]), np.array([1e-4, 3e-4]))
    index = emap.grid.index_from_position((0.0, 0.0))
    assert emap.grid["elevation"][index] == pytest.approx((3e-4 * 0.0 + 1e-4 * 0.02) / 4e-4)
    assert emap.grid["variance"][index] == pytest.approx(1e-4 * 3e-4 / 4e-4)


def test_outlier_above_in_the_same_scan_wins_below_is_dropped():
    emap = ElevationMap((0.2, 0.2), 0.02)
    stats = emap.add(np.array([[0, 0, 0.0], [0, 0, 0.5], [0, 0, -0.5]]), np.full(3, 1e-4))
    index = emap.grid.index_from_position((0, 0))
    assert emap.grid["elevation"][index] == pytest.approx(0.5)
    assert (stats.new, stats.replaced_higher, stats.dropped_lower) == (1, 1, 1)


def test_outlier_in_a_later_scan_adds_multi_height_noise():
    cfg = MapConfig()
    emap = ElevationMap((0.2, 0.2), 0.02)
    emap.add(np.array([[0, 0, 0.0]]), np.array([1e-4]))
    stats = emap.add(np.array([[0, 0, 0.5]]), np.array([1e-4]))
    index = emap.grid.index_from_position((0, 0))
    assert emap.grid["elevation"][index] == 0.0
    assert emap.grid["variance"][index] == pytest.approx(1e-4 + cfg.multi_height_noise_m2)
    assert stats.multi_height == 1


def test_zero_variance_is_clamped_and_never_makes_nan():
    emap = ElevationMap((0.2, 0.2), 0.02)
    emap.add(np.array([[0, 0, 0.1], [0, 0, 0.1]]), np.zeros(2))
    index = emap.grid.index_from_position((0, 0))
    assert np.isfinite(emap.grid["elevation"][index])
    assert emap.grid["variance"][index] == pytest.approx(MapConfig().min_variance_m2)


def test_too_uncertain_measurements_are_rejected():
    emap = ElevationMap((0.2, 0.2), 0.02)
    stats = emap.add(np.array([[0, 0, 0.1]]), np.array([5.0]))
    assert stats.too_uncertain == 1 and not emap.grid.valid_mask().any()


@pytest.mark.parametrize(
    ("points", "variances", "match"),
    [
        (np.zeros((3, 2)), np.zeros(3), "points_map"),
        (np.zeros((3, 3)), np.zeros(2), "var_m2"),
        (np.array([[0, 0, np.nan]]), np.zeros(1), "NaN"),
        (np.zeros((1, 3)), np.array([np.inf]), "var_m2"),
        (np.zeros((1, 3)), np.array([-1.0]), "negative"),
    ],
)
def test_bad_measurements_leave_the_map_unchanged(points, variances, match):
    emap = ElevationMap((0.2, 0.2), 0.02)
    emap.add(np.array([[0.05, 0.05, 0.2]]), np.array([1e-3]))
    before = {name: emap.grid[name].copy() for name in RAW_LAYERS}
    with pytest.raises(ValueError, match=match):
        emap.add(points, variances)
    for name in RAW_LAYERS:
        np.testing.assert_array_equal(emap.grid[name], before[name])


def test_points_outside_are_counted():
    emap = ElevationMap((0.2, 0.2), 0.02)
    stats = emap.add(np.array([[5.0, 0, 0], [0, 0, 0]]), np.full(2, 1e-3))
    assert stats.outside == 1 and stats.new == 1


@given(st.integers(0, 10_000), st.sampled_from([1, 2, 3]))
def test_kernel_matches_one_by_one_reference(seed, min_support_scans):
    """Many points crowd a few cells over several scans: every rule fires, the order must be respected."""
    rng = np.random.default_rng(seed)
    cfg = MapConfig(
        length_m=(0.1, 0.1),
        resolution_m=0.02,
        max_variance_m2=0.05,
        multi_height_noise_m2=1e-3,
        min_support_scans=min_support_scans,
    )
    emap = ElevationMap(config=cfg)
    g = emap.grid
    layers = {name: g[name].copy() for name in RAW_LAYERS}
    cell_scan = np.full(g.size, -1, dtype=np.int64)
    for scan in range(1, 5):
        n = int(rng.integers(1, 40))
        points = np.column_stack(
            [rng.uniform(-0.05, 0.05, (n, 2)), rng.choice([0.0, 0.05, 0.3, -0.2], n) + rng.normal(0, 0.01, n)]
        )
        variances = rng.choice([0.0, 1e-5, 1e-3, 0.04, 0.2], n)
        emap.add(points, variances, stamp_s=float(scan))
        idx, inside = g.unwrapped_indices(points[:, :2])
        buf = g.buffer_from_unwrapped(idx[inside])
        reference_add(
            layers,
            cell_scan,
            buf[:, 0],
            buf[:, 1],
            points[inside, 2],
            variances[inside],
            scan,
            float(scan),
            cfg,
        )
        for name in RAW_LAYERS:
            np.testing.assert_array_equal(g[name], layers[name], err_msg=name)


@given(
    st.floats(-1, 1),
    st.floats(1e-5, 1.0),
    st.floats(-1, 1),
    st.floats(1e-5, 1.0),
)
def test_kalman_update_properties(h, var_h, z, var_z):
    """Fused height lies between the two; fused variance is below both (to the clamp)."""
    cfg = MapConfig(mahalanobis_threshold=1e9)  # no gating: always fuse
    emap = ElevationMap((0.1, 0.1), 0.02, config=cfg)
    emap.add(np.array([[0, 0, h]]), np.array([var_h]))
    emap.add(np.array([[0, 0, z]]), np.array([var_z]))
    index = emap.grid.index_from_position((0, 0))
    fused_h, fused_var = emap.grid["elevation"][index], emap.grid["variance"][index]
    assert min(h, z) - 1e-12 <= fused_h <= max(h, z) + 1e-12
    assert fused_var <= min(var_h, var_z) + 1e-15
    assert fused_var == pytest.approx(max(var_h * var_z / (var_h + var_z), cfg.min_variance_m2))


def _one_cell_scans(min_support_scans, heights):
    """A map with a lone cell at (0.05, 0.05) measured once per scan at each of `heights` (sigma 1 cm)."""
    emap = ElevationMap((0.2, 0.2), 0.02, config=MapConfig(min_support_scans=min_support_scans))
    stats = [emap.add(np.array([[0.05, 0.05, z]]), np.array([1e-4])) for z in heights]
    return emap, emap.grid.index_from_position((0.05, 0.05)), stats


def test_a_cell_one_scan_measured_is_left_out_of_the_fused_map():
    emap, index, _ = _one_cell_scans(2, [0.4])
    assert emap.grid["support"][index] == 1 and emap.grid["elevation"][index] == pytest.approx(0.4)
    fused = emap.fused()
    assert not np.isfinite(fused["elevation"]).any() and not np.isfinite(fused["variance"]).any()
    # elevation_mapping's rule (1) shows it
    plain, _, _ = _one_cell_scans(1, [0.4])
    assert plain.fused()["elevation"][index] == pytest.approx(0.4)


def test_a_second_agreeing_scan_confirms_a_cell():
    emap, index, stats = _one_cell_scans(2, [0.40, 0.41])
    assert stats[1].fused == 1 and emap.grid["support"][index] == 2
    assert emap.fused()["elevation"][index] == pytest.approx(0.405)


def test_points_of_one_scan_support_a_cell_once():
    emap = ElevationMap((0.2, 0.2), 0.02, config=MapConfig(min_support_scans=2))
    emap.add(np.array([[0.05, 0.05, 0.4], [0.05, 0.05, 0.4]]), np.full(2, 1e-4))
    index = emap.grid.index_from_position((0.05, 0.05))
    assert emap.grid["support"][index] == 1 and not np.isfinite(emap.fused()["elevation"]).any()


def test_an_unconfirmed_false_height_yields_to_the_next_scans():
    """A false first match (0.6 m over a 0.1 m floor) is replaced by the next frame and confirmed by the third;
    with elevation_mapping's rule the false height stays and the true ones only add multi-height noise."""
    emap, index, stats = _one_cell_scans(2, [0.6, 0.1, 0.1])
    assert stats[1].replaced_unconfirmed == 1 and stats[2].fused == 1
    assert emap.grid["support"][index] == 2
    assert emap.fused()["elevation"][index] == pytest.approx(0.1)
    plain, _, plain_stats = _one_cell_scans(1, [0.6, 0.1, 0.1])
    assert plain.fused()["elevation"][index] == pytest.approx(0.6)
    assert [s.multi_height for s in plain_stats[1:]] == [1, 1]


def test_a_confirmed_cell_keeps_its_height_against_a_lone_outlier():
    emap, index, stats = _one_cell_scans(2, [0.1, 0.1, 0.6])
    assert stats[2].multi_height == 1 and stats[2].replaced_unconfirmed == 0
    assert emap.grid["elevation"][index] == pytest.approx(0.1) and emap.grid["support"][index] == 2


@pytest.mark.parametrize("value", [0, -1, 1.5, True])
def test_min_support_scans_must_be_a_positive_integer(value):
    with pytest.raises(ValueError, match="min_support_scans"):
        MapConfig(min_support_scans=value)
