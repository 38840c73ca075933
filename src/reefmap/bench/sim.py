"""Simulator benchmarks: `render_fps` (512x384, ray casting + default optics), `raycast_fps` (geometry only)
and `open3d_raycast_ratio` (our ray casting time / Open3D `RaycastingScene.cast_rays` on the same
triangulated heightfield and rays, range only), on a frame of the `reef` scenario."""

from __future__ import annotations

import logging
import math

import numpy as np

from reefmap.bench.timing import median_seconds
from reefmap.sim.config import SimConfig
from reefmap.sim.frames import frame_rng
from reefmap.sim.optics import form_image
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.scenarios import make_scenario

__all__ = ["run_sim_bench"]

logger = logging.getLogger(__name__)


def run_sim_bench(repeats: int = 30) -> dict[str, float]:
    """Run the simulator benchmarks; returns the named figures."""
    cfg = SimConfig()
    scenario = make_scenario("reef", 0)
    renderer = TerrainRenderer(scenario.terrain, cfg.max_range_m)
    camera = cfg.camera.camera()
    map_from_sensor = scenario.path[20].map_from_base @ cfg.camera.base_from_sensor()
    rng = frame_rng(0, 20)

    def frame() -> None:
        geometry = renderer.render(camera, map_from_sensor)
        form_image(geometry, camera, cfg.optics, rng, time_s=4.0)

    render_s = median_seconds(frame, repeats=repeats)
    cast_s = median_seconds(lambda: renderer.render(camera, map_from_sensor), repeats=repeats)
    results = {"render_fps": 1.0 / render_s, "raycast_fps": 1.0 / cast_s}
    try:
        import open3d as o3d
    except ImportError as exc:
        logger.warning("open3d is not importable (%s): open3d_raycast_ratio skipped", exc)
        results["open3d_raycast_ratio"] = math.nan
        return results
    vertices, triangles = scenario.terrain.triangles()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
    rays = np.einsum("ij,hwj->hwi", map_from_sensor.rotation, camera.pixel_rays).reshape(-1, 3)
    query = o3d.core.Tensor(
        np.hstack([np.broadcast_to(map_from_sensor.translation_m, rays.shape), rays]).astype(np.float32)
    )
    o3d_s = median_seconds(lambda: scene.cast_rays(query), repeats=repeats)
    results["open3d_raycast_fps"] = 1.0 / o3d_s
    results["open3d_raycast_ratio"] = cast_s / o3d_s
    return results
