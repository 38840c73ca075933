import math

import numpy as np
import pytest

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.elevation_map import ElevationMap
from reefmap.mapping.mapper import ElevationMapper
from reefmap.mapping.visibility import cells_seen_through


def _reference(elevation, variance, start, top_left, res, origin, points, std, margin):
    """One ray sample at a time, positions through GridMap-style index arithmetic."""
    rows, cols = elevation.shape
    marks = np.zeros(elevation.shape, dtype=bool)
    for p, s in zip(points, std, strict=True):
        d = p - origin
        length, horizontal = np.linalg.norm(d), np.linalg.norm(d[:2])
        if horizontal == 0:
            continue
        stop = min(max((length - 2 * s - 2 * res) / length, 0.0), 1.0)
        for k in range(int(stop * horizontal / res)):
            q = origin + (k + 0.5) * res / horizontal * d
            ur, uc = math.floor((top_left[0] - q[0]) / res), math.floor((top_left[1] - q[1]) / res)
            if 0 <= ur < rows and 0 <= uc < cols:
                r, c = (ur + start[0]) % rows, (uc + start[1]) % cols
                if np.isfinite(elevation[r, c]) and elevation[r, c] - 2 * math.sqrt(variance[r, c]) > q[2] + margin:
                    marks[r, c] = True
    return marks


def test_fast_kernel_matches_the_reference(rng):
    for _ in range(5):
        elevation = rng.normal(0.0, 0.4, (60, 50))
        elevation[rng.random(elevation.shape) < 0.3] = np.nan
        variance = rng.uniform(1e-4, 1e-2, elevation.shape)
        start = (int(rng.integers(60)), int(rng.integers(50)))
        top_left = (3.0, 1.0)
        origin = np.array([rng.uniform(0.5, 2.5), rng.uniform(-1.0, 1.0), 1.0])
        points = np.column_stack([rng.uniform(0, 3, 40), rng.uniform(-1, 1, 40), rng.uniform(-0.5, 0.3, 40)])
        std = rng.uniform(0, 0.3, 40)
        fast = cells_seen_through(elevation, variance, start, top_left, 0.05, origin, points, std, 0.02)
        np.testing.assert_array_equal(
            fast, _reference(elevation, variance, start, top_left, 0.05, origin, points, std, 0.02)
        )
    with pytest.raises(ValueError, match="points"):
        cells_seen_through(elevation, variance, start, top_left, 0.05, origin, points[:, :2], std, 0.02)


def _single_ray_map():
    emap = ElevationMap(config=MapConfig(length_m=(6.0, 2.0), resolution_m=0.02))
    emap.move((2.0, 0.0))
    return emap


def test_a_cell_above_the_ray_is_cleared_and_others_stay():
    emap = _single_ray_map()
    origin = np.array([0.0, 0.0, 1.0])
    target = np.array([[4.0, 0.0, 0.0]])  # the ray falls 0.25 m per metre: 0.5 m high at x = 2
    heights = {2.0: 0.8, 1.0: 0.3, 3.97: 0.05}  # above the ray / below it / near the end (within the stop)
    emap.add(np.array([[x, 0.0, h] for x, h in heights.items()]), np.full(3, 1e-4))
    cleared = emap.clear_seen_through(origin, target, np.zeros(1))
    assert cleared == 1
    g = emap.grid
    for x, h in heights.items():
        value = g["elevation"][g.index_from_position((x, 0.0))]
        assert np.isnan(value) if x == 2.0 else value == pytest.approx(h), x
    # a cell whose lower limit h - 2 sigma reaches down to the ray is kept: the ray may have grazed it
    emap.add(np.array([[2.5, 0.0, 0.5]]), np.array([0.01]))  # ray at 0.375 m there, h - 2 sigma = 0.3
    assert emap.clear_seen_through(origin, target, np.zeros(1)) == 0
    with pytest.raises(ValueError, match="sensor_origin_m"):
        emap.clear_seen_through([0.0, np.nan, 1.0], target, np.zeros(1))
    with pytest.raises(ValueError, match="range std"):
        emap.clear_seen_through(origin, target, -np.ones(1))


def test_mapper_cleans_up_only_when_enabled_and_given_the_sensor():
    pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, 1.0]), np.eye(6) * 1e-8)
    wrong = np.array([[2.0, 0.0, 0.8]])
    through = np.array([[4.0, 0.0, 0.0]])
    for enabled, give_origin, expect_cleared in ((True, True, 1), (True, False, 0), (False, True, 0)):
        mapper = ElevationMapper(MapConfig(length_m=(10.0, 2.0), visibility_cleanup=enabled))
        mapper.process(1, pose, wrong, np.array([1e-4]))
        kwargs = {"sensor_origin_m": [0.0, 0.0, 1.0], "range_std_m": [0.0]} if give_origin else {}
        stats = mapper.process(2, pose, through, np.array([1e-4]), **kwargs)
        assert stats.seen_through == expect_cleared
    mapper = ElevationMapper(MapConfig(length_m=(10.0, 2.0)))
    mapper.process(1, pose, wrong, np.array([1e-4]))
    before = mapper.map.grid["elevation"].copy()
    with pytest.raises(ValueError, match="range_std_m"):
        mapper.process(2, pose, through, np.array([1e-4]), sensor_origin_m=[0, 0, 1], range_std_m=[0.0, 1.0])
    np.testing.assert_array_equal(mapper.map.grid["elevation"], before)
    with pytest.raises(ValueError, match="visibility_margin_m"):
        MapConfig(visibility_margin_m=-1.0)
