import math

import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.sim.raycast import coprime_stride
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import Terrain

CAMERA = PinholeCamera.from_fov(64, 48, 80.0)


def _looking(pitch_down_deg: float, position, yaw_deg: float = 0.0) -> Transform:
    a = math.radians(pitch_down_deg)
    mount = Transform(
        np.column_stack([[0, -1, 0], [-math.sin(a), 0, -math.cos(a)], [math.cos(a), 0, -math.sin(a)]]), np.zeros(3)
    )
    return Transform.from_ypr(math.radians(yaw_deg), 0, 0, position) @ mount


def _plane(slope_x: float, slope_y: float, level: float, extent=(-5, 15, -8, 8), res=0.02) -> Terrain:
    xs = np.arange(extent[0], extent[1] + 1e-9, res)
    ys = np.arange(extent[2], extent[3] + 1e-9, res)
    h = level + slope_x * xs[:, None] + slope_y * ys[None, :]
    return Terrain.from_array(h, res, (extent[0], extent[2]))


def _analytic_plane_range(origin, rays, slope_x, slope_y, level):
    # plane: z = level + sx x + sy y  ->  n . p = level with n = (-sx, -sy, 1)
    n = np.array([-slope_x, -slope_y, 1.0])
    denom = rays @ n
    with np.errstate(divide="ignore"):
        t = (level - origin @ n) / denom
    return np.where(t > 0, t, np.inf)


@pytest.mark.parametrize(("slope_x", "slope_y"), [(0.0, 0.0), (0.2, -0.1), (-0.15, 0.3)])
def test_planes_give_exact_ranges(slope_x, slope_y):
    terrain = _plane(slope_x, slope_y, -1.0)
    pose = _looking(35.0, [0.5, 0.2, 0.3], yaw_deg=10.0)
    geometry = TerrainRenderer(terrain).render(CAMERA, pose)
    rays = CAMERA.pixel_rays.reshape(-1, 3) @ pose.rotation.T
    expected = _analytic_plane_range(pose.translation_m, rays, slope_x, slope_y, -1.0).reshape(48, 64)
    inside = np.isfinite(expected) & (expected < 15)
    inside &= terrain.contains(*(pose.translation_m[:2, None] + expected.ravel() * rays[:, :2].T)).reshape(48, 64)
    assert inside.sum() > 1000
    np.testing.assert_allclose(geometry.range_m[inside], expected[inside], atol=1e-5)
    normal = np.array([-slope_x, -slope_y, 1.0]) / np.linalg.norm([-slope_x, -slope_y, 1.0])
    np.testing.assert_allclose(geometry.normal_map[inside], np.broadcast_to(normal, (inside.sum(), 3)), atol=1e-6)


def test_flat_floor_straight_down_is_the_height():
    terrain = _plane(0.0, 0.0, -1.0, extent=(-3, 3, -3, 3))
    down = Transform(np.diag([1.0, -1.0, -1.0]), np.array([0.1, 0.2, 0.5]))
    geometry = TerrainRenderer(terrain).render(CAMERA, down)
    centre = CAMERA.rays(np.array([[CAMERA.cx_px, CAMERA.cy_px]]))[0]
    assert centre[2] == pytest.approx(1.0)
    # every pixel's range times the cosine to the optical axis is the height above the floor
    cos_axis = CAMERA.pixel_rays[..., 2]
    np.testing.assert_allclose(geometry.range_m * cos_axis, 1.5, atol=1e-6)
    assert geometry.hit.all()


def test_sphere_bommie_matches_analytic_ray_sphere():
    """A spherical cap (radius 0.8 m, 0.5 m high) sampled at 2 cm: median |dr| <= 2 mm, p99 <= 1 cm."""
    res, radius, centre_z = 0.02, 0.8, -0.3 - 0.8 + 0.5
    xs = np.arange(-2, 6, res)
    ys = np.arange(-3, 3, res)
    x, y = np.meshgrid(xs, ys, indexing="ij")
    cx, cy = 2.5, 0.3
    r2 = (x - cx) ** 2 + (y - cy) ** 2
    cap = centre_z + np.sqrt(np.clip(radius**2 - r2, 0, None))
    h = np.maximum(-0.3, np.where(r2 < radius**2, cap, -0.3))
    terrain = Terrain.from_array(h, res, (xs[0], ys[0]))
    camera = PinholeCamera.from_fov(160, 120, 70.0)
    pose = _looking(20.0, [0.5, 0.2, 0.4])
    geometry = TerrainRenderer(terrain).render(camera, pose)
    rays = camera.pixel_rays.reshape(-1, 3) @ pose.rotation.T
    o = pose.translation_m - np.array([cx, cy, centre_z])
    b = rays @ o
    disc = b**2 - (o @ o - radius**2)
    t = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
    hit_point_z = pose.translation_m[2] + t * rays[:, 2]
    on_cap = (disc > 0) & (t > 0) & (hit_point_z > -0.3 + 0.05)
    rendered = geometry.range_m.ravel()
    assert on_cap.sum() > 500
    err = np.abs(rendered[on_cap] - t[on_cap])
    assert np.median(err) <= 0.002
    assert np.percentile(err, 99) <= 0.01


def test_open3d_raycasting_agrees_on_a_procedural_reef():
    o3d = pytest.importorskip("open3d")
    from reefmap.sim.terrain import make_terrain

    terrain = make_terrain("bommies", 4, (0, 8, -3, 3), 0.02)
    camera = PinholeCamera.from_fov(128, 96, 80.0)
    pose = _looking(20.0, [0.5, 0.0, terrain.max_height_m() + 0.3])
    geometry = TerrainRenderer(terrain).render(camera, pose)
    vertices, triangles = terrain.triangles()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
    rays = camera.pixel_rays.reshape(-1, 3) @ pose.rotation.T
    query = np.hstack([np.broadcast_to(pose.translation_m, rays.shape), rays]).astype(np.float32)
    t_o3d = scene.cast_rays(o3d.core.Tensor(query))["t_hit"].numpy()
    both = np.isfinite(t_o3d) & np.isfinite(geometry.range_m.ravel()) & (t_o3d < 10)
    assert both.mean() > 0.3
    err = np.abs(geometry.range_m.ravel()[both] - t_o3d[both])
    assert np.median(err) <= 0.002
    assert np.percentile(err, 99) <= 0.01


def test_stereo_pair_is_offset_by_the_baseline():
    terrain = _plane(0.0, 0.0, -1.0)
    left, right = TerrainRenderer(terrain).render_stereo(CAMERA, _looking(30.0, [0, 0, 0]), 0.12)
    np.testing.assert_allclose(
        right.map_from_sensor.translation_m - left.map_from_sensor.translation_m,
        left.map_from_sensor.rotation[:, 0] * 0.12,
        atol=1e-12,
    )
    assert not np.array_equal(left.range_m, right.range_m)


def test_camera_below_terrain_is_an_error():
    terrain = _plane(0.0, 0.0, 0.0, extent=(-2, 2, -2, 2))
    with pytest.raises(ValueError, match="below the terrain"):
        TerrainRenderer(terrain).render(CAMERA, _looking(10.0, [0, 0, -0.5]))


@pytest.mark.parametrize("n", [1, 2, 7919, 15838, 384, 768])
def test_coprime_stride_visits_every_index_once(n):
    """The scattered orders of the parallel ray chunks and shaded rows are permutations (n = 7919 and its
    multiples force the stride past its start)."""
    stride = coprime_stride(n)
    assert math.gcd(stride, n) == 1
    assert sorted((k * stride) % n for k in range(n)) == list(range(n))
