"""Frame-by-frame simulation of a scenario: true and estimated poses, geometry, image, labels."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.ranging.bins import RangeBins, labels_from_range
from reefmap.sim.config import SimConfig
from reefmap.sim.navigation import dead_reckoning_estimates
from reefmap.sim.optics import form_image, random_fish
from reefmap.sim.render import GeometryImage, TerrainRenderer
from reefmap.sim.scenarios import Scenario
from reefmap.sim.trajectory import TimedPose, drift_estimates

__all__ = ["CoverageAccumulator", "SimFrame", "estimated_poses", "frame_rng", "render_frame", "simulate_scenario"]


@dataclass(frozen=True)
class SimFrame:
    """One simulated camera frame.

    Attributes:
        index: frame number.
        stamp_ns: time, ns.
        image: (H, W, 3) uint8 sRGB.
        labels: (H, W) uint8 range classes of the terrain (fish do not change them).
        range_m: (H, W) float32 true range along each ray, metres; inf where no surface.
        map_from_base: true vehicle pose.
        estimate: estimated pose with covariance.
        right_image: (H, W, 3) uint8 right stereo image, or None.
    """

    index: int
    stamp_ns: int
    image: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    range_m: NDArray[np.float32]
    map_from_base: Transform
    estimate: PoseWithCovariance
    right_image: NDArray[np.uint8] | None = None


def frame_rng(seed: int, index: int, stream: int = 0) -> np.random.Generator:
    """The random generator of one frame: independent of every other frame, so runs are resumable."""
    return np.random.default_rng(np.random.SeedSequence([seed, index, stream]))


class CoverageAccumulator:
    """Truth vertices that some ray hit within `range_m` (the cells the camera could see)."""

    def __init__(self, renderer: TerrainRenderer, range_m: float) -> None:
        self.terrain = renderer.terrain
        self.range_m = range_m
        self.mask = np.zeros(self.terrain.shape, dtype=bool)

    def add(self, points_map: NDArray, range_m: NDArray) -> None:
        """Mark the vertices nearest the hit points closer than the coverage range."""
        close = np.isfinite(range_m) & (range_m < self.range_m)
        p = points_map[close]
        i = np.rint((p[:, 0] - self.terrain.origin_m[0]) / self.terrain.resolution_m).astype(np.int64)
        j = np.rint((p[:, 1] - self.terrain.origin_m[1]) / self.terrain.resolution_m).astype(np.int64)
        ok = (i >= 0) & (i < self.mask.shape[0]) & (j >= 0) & (j < self.mask.shape[1])
        self.mask[i[ok], j[ok]] = True


def estimated_poses(path: list[TimedPose], cfg: SimConfig, rng: np.random.Generator) -> list[PoseWithCovariance]:
    """The estimated poses along a path: dead-reckoned where `cfg.nav` is set, else drifting (`cfg.drift`)."""
    if cfg.nav is not None:
        return dead_reckoning_estimates(path, cfg.nav, rng)
    return drift_estimates(path, cfg.drift, rng)


def render_frame(
    renderer: TerrainRenderer,
    camera: PinholeCamera,
    cfg: SimConfig,
    seed: int,
    index: int,
    stamp_ns: int,
    map_from_sensor: Transform,
) -> tuple[NDArray[np.uint8], GeometryImage, list]:
    """One camera frame at a pose: ((H, W, 3) uint8 image, the ray-cast geometry, the fish in it), its random
    numbers from (seed, index) as every frame of a scenario. `camera` is `cfg.camera.camera()`, made once by the
    caller: it keeps its pixel rays.

    Raises:
        ValueError: if the camera would be below the terrain.
    """
    geometry = renderer.render(camera, map_from_sensor)
    rng = frame_rng(seed, index)
    fish = random_fish(rng, camera, int(rng.integers(0, cfg.optics.max_fish + 1))) if cfg.optics.fish else []
    image, _ = form_image(geometry, camera, cfg.optics, rng, time_s=stamp_ns * 1e-9, fish=fish)
    return image, geometry, fish


def simulate_scenario(
    scenario: Scenario,
    cfg: SimConfig,
    *,
    bins: RangeBins | None = None,
    stereo: bool = False,
    coverage: CoverageAccumulator | None = None,
    renderer: TerrainRenderer | None = None,
    frames: range | None = None,
) -> Iterator[SimFrame]:
    """Render a scenario's frames in order.

    Args:
        scenario: terrain and true path.
        cfg: simulator config.
        bins: range classes for the labels.
        stereo: also render the right image of the stereo pair.
        coverage: accumulates the seen truth vertices if given.
        renderer: reuse a renderer of the scenario's terrain.
        frames: which frame indices to yield (default all); the estimated poses are always drawn for the whole
            path so that a subset gives the same poses as a full run.

    Raises:
        ValueError: if the camera would be below the terrain.
    """
    renderer = renderer or TerrainRenderer(scenario.terrain, cfg.max_range_m)
    camera = cfg.camera.camera()
    mount = cfg.camera.base_from_sensor()
    estimates = estimated_poses(scenario.path, cfg, frame_rng(scenario.seed, 0, 7))
    wanted = frames if frames is not None else range(len(scenario.path))
    for index in wanted:
        pose = scenario.path[index]
        map_from_sensor = pose.map_from_base @ mount
        image, geometry, fish = render_frame(
            renderer, camera, cfg, scenario.seed, index, pose.stamp_ns, map_from_sensor
        )
        time_s = pose.stamp_ns * 1e-9
        right = None
        if stereo:
            _, right_geometry = renderer.render_stereo(camera, map_from_sensor, cfg.camera.stereo_baseline_m)
            # the same fish, seen from the right camera (baseline along the left camera's x)
            baseline = cfg.camera.stereo_baseline_m
            right_fish = [
                replace(f, centre_sensor_m=(f.centre_sensor_m[0] - baseline, *f.centre_sensor_m[1:])) for f in fish
            ]
            right, _ = form_image(
                right_geometry, camera, cfg.optics, frame_rng(scenario.seed, index, 1), time_s=time_s, fish=right_fish
            )
        if coverage is not None:
            coverage.add(geometry.points_map.reshape(-1, 3), geometry.range_m.ravel())
        yield SimFrame(
            index=index,
            stamp_ns=pose.stamp_ns,
            image=image,
            labels=labels_from_range(geometry.range_m, bins),
            range_m=geometry.range_m,
            map_from_base=pose.map_from_base,
            estimate=estimates[index],
            right_image=right,
        )
