"""Mapping benchmarks: `map_update_hz`, `fuse_hz_std_1cm`, `fuse_hz_std_2cm`, `octomap_insert_ratio`.

- map_update_hz: one frame of 2,000 points (a camera's footprint ahead of the robot) into a 250 x 250
  map at 2 cm that already holds data, through `ElevationMap.add`.
- mapper_frame_hz: the same frame through `ElevationMapper.process`: motion update of every cell (the pose
  covariance grows each frame), window move, then the measurement update.
- fuse_hz_std_*: `ElevationMap.fused()` of a fully observed 250 x 250 map whose horizontal std is 1 or 2 cm
  in every cell.
- dive_fold_ms: folding the 4 rows (1,000 cells) a frame leaves behind at 0.4 m/s and 5 Hz from a fully observed
  250 x 250 window into the dive map (`DiveMap.fold` of `GridMap.leaving_mask`), the tiles already made.
- octomap_insert_ratio: our update time / OctoMap's `insertPointCloud` of the same 2,000 points with the
  sensor origin, at 2 cm (PyPI octomap-python), timed in the same run. Below 1 means we are faster.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from reefmap.bench.timing import median_seconds
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_map import DiveMap
from reefmap.mapping.elevation_map import ElevationMap
from reefmap.mapping.mapper import ElevationMapper
from reefmap.sim.analytic import SineTerrain, perfect_measurements

__all__ = ["run_mapping_bench"]

logger = logging.getLogger(__name__)

POINTS = 2000


def _frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    terrain = SineTerrain(amplitude_m=0.1)
    sensor = Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, 1.0]) @ Transform(
        np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]), np.zeros(3)
    )
    points = perfect_measurements(terrain, sensor, rng, POINTS, min_distance_m=0.3, max_distance_m=2.4)
    var = rng.uniform(1e-4, 1e-2, POINTS)
    return points, var, sensor.translation_m


def _filled_map(std_m: float, rng: np.random.Generator) -> ElevationMap:
    emap = ElevationMap(config=MapConfig())
    g = emap.grid
    g["elevation"][...] = rng.normal(0.0, 0.05, g.size)
    g["variance"][...] = rng.uniform(1e-4, 1e-2, g.size)
    g["horizontal_variance_x"][...] = std_m**2
    g["horizontal_variance_y"][...] = std_m**2
    g["horizontal_variance_xy"][...] = 0.0
    g["time"][...] = 0.0
    return emap


def _dive_fold_seconds(rng: np.random.Generator, repeats: int) -> float:
    window = _filled_map(0.01, rng)
    window.grid["support"][...] = 1.0
    dive = DiveMap(window, window.config)
    leaving = window.grid.leaving_mask(window.grid.position_m + (0.08, 0.0))
    dive.fold(window)  # the tiles exist, as they do after the first metres of a dive
    seconds = median_seconds(lambda: dive.fold(window, leaving), repeats=max(repeats, 50))
    dive.close()
    return seconds


def run_mapping_bench(repeats: int = 30) -> dict[str, float]:
    """Run the mapping benchmarks; returns the named figures."""
    rng = np.random.default_rng(0)
    points, var, origin = _frame(rng)
    emap = _filled_map(0.01, rng)
    update_s = median_seconds(lambda: emap.add(points, var), repeats=max(repeats, 50))
    results: dict[str, float] = {"map_update_hz": 1.0 / update_s}
    mapper = ElevationMapper(MapConfig())
    frame = {"k": 0}
    cov_rate = np.diag([1e-6, 1e-6, 1e-7, 0.0, 0.0, 1e-7])

    def mapper_frame() -> None:
        frame["k"] += 1
        k = frame["k"]
        # 1 cm per frame forward: the window moves every other frame.
        pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [0.01 * k, 0.0, 1.0]), cov_rate * k)
        mapper.process(k * 100_000_000, pose, points + [0.01 * k, 0.0, 0.0], var)

    results["mapper_frame_hz"] = 1.0 / median_seconds(mapper_frame, repeats=max(repeats, 50))
    for std_cm in (1, 2):
        fmap = _filled_map(std_cm / 100.0, rng)
        fuse_s = median_seconds(fmap.fused, repeats=repeats)
        results[f"fuse_hz_std_{std_cm}cm"] = 1.0 / fuse_s
    results["dive_fold_ms"] = 1e3 * _dive_fold_seconds(rng, repeats)
    try:
        import octomap
    except ImportError:
        logger.warning("octomap-python is not installed: octomap_insert_ratio skipped")
        results["octomap_insert_ratio"] = math.nan
        return results
    tree_holder: dict[str, object] = {}

    def new_tree() -> None:
        tree_holder["tree"] = octomap.OcTree(0.02)

    def insert() -> None:
        tree_holder["tree"].insertPointCloud(points, origin)

    octomap_s = median_seconds(insert, repeats=max(repeats, 50), setup=new_tree)
    results["octomap_insert_hz"] = 1.0 / octomap_s
    results["octomap_insert_ratio"] = update_s / octomap_s
    return results
