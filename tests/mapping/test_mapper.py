import math

import numpy as np
import pytest

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.elevation_map import RAW_LAYERS
from reefmap.mapping.mapper import ElevationMapper
from reefmap.sim.analytic import (
    FlatTerrain,
    SineTerrain,
    SlopedTerrain,
    StepTerrain,
    perfect_measurements,
)

# Forward camera (optical z = base x) pitched down 30 degrees, 1 m above the seabed.
PITCH = math.radians(30)
BASE_FROM_SENSOR = Transform(
    np.column_stack([[0, -1, 0], [-math.sin(PITCH), 0, -math.cos(PITCH)], [math.cos(PITCH), 0, -math.sin(PITCH)]]),
    np.zeros(3),
)


def _fly(terrain, frames=40, step_m=0.075, cov_rate=None, seed=0, points=1500):
    rng = np.random.default_rng(seed)
    mapper = ElevationMapper(MapConfig())
    all_points = []
    for k in range(frames):
        map_from_base = Transform.from_ypr(0.0, 0.0, 0.0, [k * step_m, 0.0, 1.0])
        cov = np.zeros((6, 6)) if cov_rate is None else cov_rate * k
        pts = perfect_measurements(
            terrain, map_from_base @ BASE_FROM_SENSOR, rng, points, min_distance_m=0.4, max_distance_m=2.2
        )
        mapper.process(k * 100_000_000, PoseWithCovariance(map_from_base, cov), pts, np.full(points, 1e-6))
        all_points.append(pts)
    return mapper, np.concatenate(all_points)


TERRAINS = {
    "flat": FlatTerrain(-0.2),
    "sloped": SlopedTerrain(0.0, 0.3, -0.1),
    "sine": SineTerrain(0.0, 0.1, 2.0, 3.0),
    "step": StepTerrain(0.0, 0.3, 2.0),
}


@pytest.mark.parametrize("name", list(TERRAINS))
def test_perfect_measurements_reconstruct_analytic_terrain(name):
    terrain = TERRAINS[name]
    mapper, points = _fly(terrain)
    g = mapper.map.grid
    x, y = g.cell_positions()
    truth = terrain.height_m(x, y)
    valid = g.valid_mask()
    assert valid.sum() > 5000
    # unseen cells stay NaN: the valid cells are exactly those some point fell into
    idx, inside = g.unwrapped_indices(points[:, :2])
    hit = np.zeros(g.size, dtype=bool)
    buf = g.buffer_from_unwrapped(idx[inside])
    hit[buf[:, 0], buf[:, 1]] = True
    np.testing.assert_array_equal(valid, hit)
    raw_rmse = np.sqrt(np.mean((g["elevation"][valid] - truth[valid]) ** 2))
    assert raw_rmse <= 0.005, f"{name}: raw RMSE {raw_rmse * 1000:.2f} mm"
    fused = mapper.fused()
    err = fused["elevation"][valid] - truth[valid]
    inside_bounds = (fused["lower_bound"][valid] <= truth[valid] + 1e-9) & (
        truth[valid] <= fused["upper_bound"][valid] + 1e-9
    )
    if name == "step":
        # fusion blends the two cells beside the edge (as elevation_mapping), but the bounds keep the truth
        assert inside_bounds.mean() >= 0.99
    else:
        assert np.sqrt(np.mean(err**2)) <= 0.005, f"{name}: fused RMSE {np.sqrt(np.mean(err**2)) * 1000:.2f} mm"
    assert np.all(fused["lower_bound"][valid] <= fused["elevation"][valid])
    assert np.all(fused["elevation"][valid] <= fused["upper_bound"][valid])


def test_pose_uncertainty_growth_widens_the_bounds_but_keeps_nans_out():
    cov_rate = np.diag([1e-5, 1e-5, 1e-6, 0.0, 0.0, 1e-5])
    certain, _ = _fly(TERRAINS["sine"], frames=20)
    drifting, _ = _fly(TERRAINS["sine"], frames=20, cov_rate=cov_rate)
    valid = drifting.map.grid.valid_mask()
    np.testing.assert_array_equal(valid, certain.map.grid.valid_mask())
    a, b = certain.fused(), drifting.fused()
    width_a = (a["upper_bound"] - a["lower_bound"])[valid].mean()
    width_b = (b["upper_bound"] - b["lower_bound"])[valid].mean()
    assert width_b > width_a
    assert np.all(np.isfinite(b["elevation"][valid]))


def _state(mapper):
    return {name: mapper.map.grid[name].copy() for name in RAW_LAYERS}, mapper.map.grid.start_index


def _assert_unchanged(mapper, state):
    layers, start = state
    assert mapper.map.grid.start_index == start
    for name in RAW_LAYERS:
        np.testing.assert_array_equal(mapper.map.grid[name], layers[name], err_msg=name)


def test_bad_frames_raise_and_leave_the_map_as_it_was():
    mapper, _ = _fly(TERRAINS["flat"], frames=3)
    state = _state(mapper)
    last = mapper.last_stamp_ns
    pose = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [1.0, 0.5, 1.0]), np.eye(6) * 1e-4)
    good_points = np.array([[1.5, 0.5, -0.2]])
    with pytest.raises(ValueError, match="not after"):
        mapper.process(last, pose, good_points, np.ones(1) * 1e-3)
    with pytest.raises(ValueError, match="integer"):
        mapper.process(float(last + 10**9), pose, good_points, np.ones(1) * 1e-3)
    with pytest.raises(ValueError, match="PoseWithCovariance"):
        mapper.process(last + 10**9, Transform(), good_points, np.ones(1) * 1e-3)
    with pytest.raises(ValueError, match="NaN"):
        mapper.process(last + 10**9, pose, np.array([[np.nan, 0, 0]]), np.ones(1) * 1e-3)
    with pytest.raises(ValueError, match="var_m2"):
        mapper.process(last + 10**9, pose, good_points, np.ones(2))
    # a pose that cannot even be built: NaN translation, non-PSD covariance
    with pytest.raises(ValueError, match="translation"):
        Transform.from_ypr(0, 0, 0, [np.nan, 0, 0])
    with pytest.raises(ValueError, match="positive semi-definite"):
        PoseWithCovariance(Transform(), -np.eye(6))
    _assert_unchanged(mapper, state)
    assert mapper.last_stamp_ns == last and mapper.frames == 3
    # and the mapper still works afterwards
    stats = mapper.process(last + 10**9, pose, good_points, np.ones(1) * 1e-3)
    assert stats.update.points == 1


def test_window_follows_the_robot():
    mapper, _ = _fly(TERRAINS["flat"], frames=30, step_m=0.2)
    np.testing.assert_allclose(mapper.map.grid.position_m, [29 * 0.2, 0.0], atol=0.011)


@pytest.mark.parametrize("x_m", [1e30, 1e7, 50.0])
def test_one_absurd_or_jumping_pose_is_refused_and_the_map_kept(x_m):
    """A finite but absurd position, or a jump farther than the vehicle can move between two stamps, is a
    bad frame: refused, the map (cells and window) as it was, and the next good frame maps on."""
    mapper, _ = _fly(TERRAINS["flat"], frames=10)
    state = _state(mapper)
    last = mapper.last_stamp_ns
    far = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [x_m, 0.0, 1.0]), np.eye(6) * 1e-4)
    with pytest.raises(ValueError, match=r"map_from_base: (the pose jumps|position)"):
        mapper.process(last + 100_000_000, far, np.array([[x_m + 0.5, 0.0, -0.2]]), np.ones(1) * 1e-3)
    _assert_unchanged(mapper, state)
    near = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [1.0, 0.0, 1.0]), np.eye(6) * 1e-4)
    stats = mapper.process(last + 200_000_000, near, np.array([[1.5, 0.0, -0.2]]), np.ones(1) * 1e-3)
    assert stats.update.points == 1 and mapper.frames == 11


def test_a_stamp_beyond_int64_is_refused_and_later_frames_map():
    mapper, _ = _fly(TERRAINS["flat"], frames=3)
    last = mapper.last_stamp_ns
    pose = PoseWithCovariance(Transform.from_ypr(0, 0, 0, [0.3, 0.0, 1.0]), np.eye(6) * 1e-4)
    with pytest.raises(ValueError, match=r"outside \[0, 2\^63\)"):
        mapper.process(2**70, pose, np.zeros((0, 3)), np.zeros(0))
    assert mapper.process(last + 100_000_000, pose, np.zeros((0, 3)), np.zeros(0)).stamp_ns == last + 100_000_000
