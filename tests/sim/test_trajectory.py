import numpy as np
import pytest

from reefmap.sim.terrain import Terrain, make_terrain
from reefmap.sim.trajectory import DriftConfig, drift_estimates, lawnmower, nees, terrain_following, transect


def test_transect_is_straight_and_timed():
    path = transect((0, 0, 1), (12, 0, 1), 0.4, 5.0)
    assert len(path) == 151
    np.testing.assert_allclose(path[-1].map_from_base.translation_m, [12, 0, 1])
    assert path[1].stamp_ns - path[0].stamp_ns == 200_000_000


def test_lawnmower_turns_and_covers_lanes():
    path = lawnmower((0, 0, 1), 4.0, 3, 1.0, 1.0, 10.0)
    ys = np.array([p.map_from_base.translation_m[1] for p in path])
    assert set(np.round(ys[np.isclose(ys % 1.0, 0.0)], 6)) >= {0.0, 1.0, 2.0}


def test_terrain_following_keeps_clearance():
    terrain = make_terrain("bommies", 2, (-1, 10, -3, 3))
    path = terrain_following(transect((0, 0, 1), (8, 0, 1), 0.5, 2.0), terrain.height_m, 0.5)
    for pose in path:
        x, y, z = pose.map_from_base.translation_m
        assert z - terrain.height_m(x, y) >= 0.5 - 1e-9


def test_nees_of_the_drift_model_is_consistent():
    """Over many seeds the mean NEES of a 6-D Gaussian error is 6 (here within 4 %)."""
    path = transect((0, 0, 1), (6, 0, 1), 0.5, 5.0)
    values = []
    for seed in range(400):
        est = drift_estimates(path, DriftConfig(), np.random.default_rng(seed))
        values += [nees(path[k].map_from_base, est[k]) for k in (5, 30, 60)]
    assert np.mean(values) == pytest.approx(6.0, rel=0.04)


def test_drift_grows_and_roll_pitch_stay_bounded():
    path = transect((0, 0, 1), (30, 0, 1), 0.5, 5.0)
    est = drift_estimates(path, DriftConfig(), np.random.default_rng(0))
    assert est[-1].covariance[0, 0] > est[1].covariance[0, 0]
    assert est[-1].covariance[3, 3] == est[1].covariance[3, 3]


def test_terrain_from_array_and_errors(tmp_path):
    t = Terrain.from_array(np.zeros((3, 4)), 0.5, (1.0, 2.0))
    assert t.extent_m == (1.0, 2.0, 2.0, 3.5)
    assert t.height_m(1.25, 2.25) == 0.0
    with pytest.raises(ValueError, match="NaN"):
        Terrain.from_array(np.full((3, 3), np.nan), 0.5)
    with pytest.raises(ValueError, match="outside"):
        t.height_m(0.0, 0.0)
    with pytest.raises(ValueError, match="family"):
        make_terrain("volcano", 0, (0, 1, 0, 1))


def test_terrain_bilinear_height_and_normal_and_rescale():
    xs = np.arange(0, 2.001, 0.1)
    h = 0.3 * xs[:, None] + 0.0 * xs[None, :]
    t = Terrain.from_array(h, 0.1)
    assert t.height_m(0.55, 1.0) == pytest.approx(0.165)
    np.testing.assert_allclose(t.normal(0.55, 1.0), np.array([-0.3, 0, 1]) / np.hypot(0.3, 1), atol=1e-12)
    fine = t.rescaled(0.05)
    assert fine.height_m(1.234, 0.77) == pytest.approx(0.3 * 1.234)
    rough = t.with_detail(0.01, seed=1)
    assert 0.003 < np.std(rough.heights_m - t.heights_m) < 0.03


def test_triangles_cover_every_cell_with_the_vertex_heights():
    t = Terrain.from_array(np.arange(12.0).reshape(3, 4), 0.5, (1.0, 2.0))
    vertices, faces = t.triangles()
    assert vertices.shape == (12, 3) and faces.shape == (2 * 2 * 3, 3)
    np.testing.assert_allclose(vertices[5], [1.5, 2.5, 5.0])
    assert faces.max() == 11
