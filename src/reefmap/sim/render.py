"""Camera rendering of a terrain: per-pixel range along the ray, hit point, normal, albedo and hit mask."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.sim.raycast import BLOCK_CELLS, block_maxima, cast_rays
from reefmap.sim.terrain import Terrain

__all__ = ["GeometryImage", "TerrainRenderer"]


@dataclass(frozen=True)
class GeometryImage:
    """What each pixel's ray hit.

    Attributes:
        range_m: (H, W) float32 Euclidean range along the ray, metres; inf where nothing was hit.
        hit: (H, W) bool.
        points_map: (H, W, 3) float32 hit points, map frame (NaN where no hit).
        normal_map: (H, W, 3) float32 unit normals, map frame (NaN where no hit).
        albedo: (H, W, 3) float32 linear RGB (0 where no hit).
        rays_map: (H, W, 3) float32 unit ray directions, map frame.
        map_from_sensor: the camera pose.
    """

    range_m: NDArray[np.float32]
    hit: NDArray[np.bool_]
    points_map: NDArray[np.float32]
    normal_map: NDArray[np.float32]
    albedo: NDArray[np.float32]
    rays_map: NDArray[np.float32]
    map_from_sensor: Transform


class TerrainRenderer:
    """Ray caster for one terrain (its max pyramid is built once).

    Args:
        terrain: the heightfield.
        max_range_m: rays are traced this far; beyond, the pixel sees open water.
    """

    def __init__(self, terrain: Terrain, max_range_m: float = 20.0) -> None:
        if not max_range_m > 0:
            raise ValueError(f"max_range_m: must be positive, got {max_range_m}")
        self.terrain = terrain
        self.max_range_m = float(max_range_m)
        self._pyramid = block_maxima(terrain.heights_m, BLOCK_CELLS)
        self._height_range = np.array([terrain.heights_m.min(), terrain.heights_m.max()])

    def height_clearance_m(self, position_m: NDArray[np.float64]) -> float:
        """Height of a point above the terrain below it (negative: inside the terrain; inf: off the terrain)."""
        x, y, z = (float(v) for v in position_m)
        if not bool(self.terrain.contains(x, y)):
            return float("inf")
        return z - float(self.terrain.height_m(x, y))

    def render(self, camera: PinholeCamera, map_from_sensor: Transform) -> GeometryImage:
        """Cast one ray per pixel centre.

        Raises:
            ValueError: if the camera is inside (below) the terrain.
        """
        origin = np.ascontiguousarray(map_from_sensor.translation_m, dtype=np.float64)
        if self.height_clearance_m(origin) < 0:
            raise ValueError(f"camera at {origin.round(3).tolist()} is below the terrain surface")
        rays_sensor = camera.pixel_rays.reshape(-1, 3)
        n = rays_sensor.shape[0]
        range_m = np.empty(n, dtype=np.float32)
        normal = np.empty((n, 3), dtype=np.float32)
        albedo = np.empty((n, 3), dtype=np.float32)
        rays = np.empty((n, 3), dtype=np.float32)
        points = np.empty((n, 3), dtype=np.float32)
        cell_max, block_max, super_max = self._pyramid
        t = self.terrain
        cast_rays(
            origin,
            np.ascontiguousarray(map_from_sensor.rotation),
            rays_sensor,
            t.heights_m,
            t.albedo,
            cell_max,
            block_max,
            super_max,
            BLOCK_CELLS,
            np.asarray(t.origin_m, dtype=np.float64),
            t.resolution_m,
            self.max_range_m,
            self._height_range,
            range_m,
            normal,
            albedo,
            rays,
            points,
        )
        shape = (camera.height_px, camera.width_px)
        range_f32 = range_m.reshape(shape)
        return GeometryImage(
            range_m=range_f32,
            hit=np.isfinite(range_f32),
            points_map=points.reshape(*shape, 3),
            normal_map=normal.reshape(*shape, 3),
            albedo=albedo.reshape(*shape, 3),
            rays_map=rays.reshape(*shape, 3),
            map_from_sensor=map_from_sensor,
        )

    def render_stereo(
        self, camera: PinholeCamera, map_from_left: Transform, baseline_m: float
    ) -> tuple[GeometryImage, GeometryImage]:
        """Left and right images of a rectified pair; the right camera sits `baseline_m` along the left's x.

        Raises:
            ValueError: for a non-positive baseline or a camera below the terrain.
        """
        if not baseline_m > 0:
            raise ValueError(f"baseline_m: must be positive, got {baseline_m}")
        left_from_right = Transform(np.eye(3), np.array([baseline_m, 0.0, 0.0]))
        return self.render(camera, map_from_left), self.render(camera, map_from_left @ left_from_right)
