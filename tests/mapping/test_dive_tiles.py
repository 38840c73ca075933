"""The whole dive fused tile by tile against the one big grid, and the fusion's reach that makes them agree."""

import numpy as np
import pytest

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_tiles import dive_tile_keys, fused_tiles, fusion_halo_cells, needs_tiles
from reefmap.mapping.elevation_map import RAW_LAYERS, fuse_map
from reefmap.mapping.fusion import fuse_layers, fusion_reach_cells
from reefmap.mapping.mapper import ElevationMapper
from reefmap.mapping.memory import LAYERS_IN_MEMORY


def _run(heading_deg, frames=50, step_m=0.08, **config):
    """Random heights 0.3-0.9 m ahead of a vehicle moving along `heading_deg` in a 2 m window."""
    mapper = ElevationMapper(MapConfig(length_m=(2.0, 2.0), dive_tile_cells=16, **config))
    rng = np.random.default_rng(1)
    direction = np.array([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))])
    side = np.array([-direction[1], direction[0]])
    for k in range(frames):
        centre = step_m * k * direction
        ahead, across = rng.uniform(0.3, 0.9, 800), rng.uniform(-0.6, 0.6, 800)
        xy = centre + ahead[:, None] * direction + across[:, None] * side
        points = np.column_stack([xy, 0.1 * np.sin(4 * xy[:, 0]) + 0.05 * np.cos(3 * xy[:, 1])])
        pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [*centre, 0.0]), np.eye(6) * 1e-4)
        mapper.process(k * 100_000_000, pose, points, rng.uniform(1e-5, 1e-3, 800))
    return mapper


def _assert_tiles_match_the_whole(mapper):
    """Each tile against the one grid over every tile's box (wider than `DiveMap.raw`'s: the window's tiles
    reach beyond its cells); `DiveMap.fused` fuses the same cells."""
    dive, window = mapper.dive, mapper.map
    t = dive.tile_cells
    keys = np.array(dive_tile_keys(dive, window))
    r0, c0 = keys.min(axis=0) * t
    raw, scan = dive.block(r0, c0, *((keys.max(axis=0) + 1) * t - (r0, c0)), window=window)
    whole = fuse_map(raw, scan, dive.config)
    assert np.count_nonzero(np.isfinite(dive.fused(window)["elevation"])) == np.count_nonzero(
        np.isfinite(whole["elevation"])
    )
    tiles = list(fused_tiles(dive, window))
    assert len(tiles) > 4
    seen = 0
    for tile in tiles:
        i, j = tile.key[0] * t - r0, tile.key[1] * t - c0
        box = (slice(i, i + t), slice(j, j + t))
        for name in whole.layers:
            np.testing.assert_array_equal(tile.fused[name], whole[name][box])  # bit for bit
        for name in RAW_LAYERS:
            np.testing.assert_array_equal(tile.raw[name], raw[name][box])
        np.testing.assert_array_equal(tile.scan, scan[box])
        np.testing.assert_allclose(tile.fused.cell_positions()[0], whole.cell_positions()[0][box], atol=1e-9)
        seen += np.count_nonzero(np.isfinite(tile.fused["elevation"]))
    assert seen == np.count_nonzero(np.isfinite(whole["elevation"])) > 3_000


@pytest.mark.parametrize("heading_deg", [0.0, 45.0, 200.0])
def test_each_tile_fuses_as_in_the_whole_dive(heading_deg):
    _assert_tiles_match_the_whole(_run(heading_deg))


def test_tiles_fuse_as_the_whole_with_the_support_test_and_a_wide_ellipse():
    mapper = _run(30.0, min_support_scans=2, support_radius_cells=3, min_horizontal_variance_m2=0.03**2)
    assert fusion_halo_cells(mapper.dive, mapper.map) >= 3 + 5
    _assert_tiles_match_the_whole(mapper)


def test_a_line_across_the_axes_is_written_in_tiles_and_one_along_them_in_one_grid():
    along, across = _run(0.0, frames=150), _run(45.0, frames=150)
    assert not needs_tiles(along.dive, along.map)
    assert needs_tiles(across.dive, across.map)
    # a box that fits the rule but not the memory left is tiled too
    rows, cols = along.dive.extent_cells(along.map)[2:]
    need = rows * cols * 8 * LAYERS_IN_MEMORY
    assert not needs_tiles(along.dive, along.map, need) and needs_tiles(along.dive, along.map, need - 1)


def test_a_part_with_the_reach_as_border_fuses_as_in_the_whole_grid():
    rng = np.random.default_rng(3)
    shape = (60, 70)
    elevation = rng.normal(0.0, 0.1, shape)
    elevation[rng.random(shape) < 0.3] = np.nan
    variance = rng.uniform(1e-4, 1e-2, shape)
    hvar = [rng.uniform(1e-5, 4e-4, shape), rng.uniform(1e-5, 4e-4, shape), rng.uniform(-1e-5, 1e-5, shape)]
    hvar[0][20, 30] = 3e-3  # one wide ellipse sets the reach
    reach = fusion_reach_cells(elevation, variance, *hvar, 0.02)
    assert reach > fusion_reach_cells(np.where(hvar[0] > 1e-3, np.nan, elevation), variance, *hvar, 0.02) >= 2
    whole = fuse_layers(elevation, variance, *hvar, 0.02)
    part = (slice(10, 40), slice(15, 50))
    border = (slice(part[0].start - reach, part[0].stop + reach), slice(part[1].start - reach, part[1].stop + reach))
    inner = (slice(reach, reach + 30), slice(reach, reach + 35))
    local = fuse_layers(*(a[border] for a in (elevation, variance, *hvar)), 0.02)
    for a, b in zip(local, whole, strict=True):
        np.testing.assert_array_equal(a[inner], b[part])
    with pytest.raises(ValueError, match="fusion_reach_cells: layers must share one 2-D shape"):
        fusion_reach_cells(elevation, variance[:5], *hvar, 0.02)
