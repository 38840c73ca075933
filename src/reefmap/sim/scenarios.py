"""The seeded scenarios of docs/architecture.md §7: `sim1`, `sim2` and the demo `reef`.

- sim1: a 12 m transect x 0 -> 12 m at y = 0, h = 1 m over a flat seabed, with coral heads and a wall beside
  the path rising higher than the vehicle (up to 1.8 m).
- sim2: the same transect over undulating terrain below the vehicle (crests up to ~0.5 m).
- reef: a coral reef of bommies on sand with rubble patches, the same transect.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from reefmap.sim.config import SimConfig
from reefmap.sim.terrain import Terrain, _blend, _texture, fractal_noise, make_terrain
from reefmap.sim.trajectory import TimedPose, transect

__all__ = ["SCENARIOS", "Scenario", "make_scenario", "scenario_with_frames"]

SCENARIOS = ("sim1", "sim2", "reef")
TRANSECT_LENGTH_M = 12.0
EXTENT_M = (-3.0, TRANSECT_LENGTH_M + 8.0, -6.0, 6.0)


@dataclass
class Scenario:
    """A terrain with the vehicle's true path over it."""

    name: str
    seed: int
    terrain: Terrain
    path: list[TimedPose]


def _sim1_terrain(seed: int, resolution_m: float) -> Terrain:
    base = make_terrain("fractal_seabed", seed, EXTENT_M, resolution_m)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 101]))
    nx, ny = base.shape
    x = base.origin_m[0] + np.arange(nx)[:, None] * resolution_m
    y = base.origin_m[1] + np.arange(ny)[None, :] * resolution_m
    h = 0.3 * base.heights_m  # a flat-ish seabed
    albedo = base.albedo
    coral = _texture("coral_brown", base.shape, resolution_m, rng, 0.45)
    rough = fractal_noise(base.shape, resolution_m, rng, max_wavelength_m=0.3)
    # Coral heads beside the path (left and right), taller than the vehicle's 1 m.
    for k, cx in enumerate(np.arange(1.5, TRANSECT_LENGTH_M + 2.0, 2.2)):
        side = 1 if k % 2 == 0 else -1
        cy = side * rng.uniform(1.1, 1.6)
        radius = rng.uniform(0.35, 0.6)
        height = rng.uniform(1.2, 1.8)
        r = np.hypot(x - cx, y - cy) / radius
        head = height * np.clip(1 - r**2, 0, None) ** 0.35 * (1 + 0.05 * rough)
        h = np.maximum(h, head)
        albedo = _blend(np.clip(head / 0.05, 0, 1), albedo, coral)
    # A wall on the right beyond the heads.
    wall = 1.6 / (1 + np.exp(-(-y - 2.6) / 0.1)) * (1 + 0.04 * rough)
    h = np.maximum(h, wall)
    rock = _texture("rock", base.shape, resolution_m, rng, 0.4)
    albedo = _blend(np.clip(wall / 0.1, 0, 1), albedo, rock)
    return Terrain(h, np.clip(albedo, 0, 1), resolution_m, base.origin_m)


def _sim2_terrain(seed: int, resolution_m: float) -> Terrain:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 102]))
    base = make_terrain("fractal_seabed", seed, EXTENT_M, resolution_m)
    nx, ny = base.shape
    x = base.origin_m[0] + np.arange(nx)[:, None] * resolution_m
    y = base.origin_m[1] + np.arange(ny)[None, :] * resolution_m
    swell = 0.2 * np.sin(2 * np.pi * x / 3.1 + rng.uniform(0, 6.3)) * np.cos(2 * np.pi * y / 4.3)
    h = 0.15 + swell + 0.4 * base.heights_m
    sand = _texture("sand", base.shape, resolution_m, rng)
    algae = _texture("algae", base.shape, resolution_m, rng, 0.4)
    return Terrain(h, _blend(np.clip((h - 0.2) / 0.3, 0, 1), sand, algae), resolution_m, base.origin_m)


def _reef_terrain(seed: int, resolution_m: float) -> Terrain:
    reef = make_terrain("bommies", seed, EXTENT_M, resolution_m, keep_clear_y=0.7)
    rubble = make_terrain("rubble", seed, EXTENT_M, resolution_m)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 103]))
    patches = np.clip(fractal_noise(reef.shape, resolution_m, rng, max_wavelength_m=4.0) - 0.6, 0, 1)
    h = np.maximum(reef.heights_m, rubble.heights_m * patches * 2)
    albedo = _blend(np.clip(patches * 3, 0, 1) * (reef.heights_m < 0.1), reef.albedo, rubble.albedo)
    return Terrain(h, np.clip(albedo, 0, 1), resolution_m, reef.origin_m)


def make_scenario(
    name: str,
    seed: int = 0,
    *,
    altitude_m: float = 1.0,
    speed_m_s: float = 0.4,
    frame_rate_hz: float = 5.0,
    resolution_m: float = 0.02,
    terrain: Terrain | None = None,
) -> Scenario:
    """Build a scenario (same seed, same scenario).

    Args:
        name: sim1, sim2 or reef.
        seed: random seed.
        altitude_m, speed_m_s, frame_rate_hz: the transect x 0 -> 12 m at y = 0.
        resolution_m: truth terrain resolution (<= 2 cm).
        terrain: a user terrain in place of the scenario's (e.g. from `--terrain FILE`).

    Raises:
        ValueError: unknown scenario, or a path that starts below or off the terrain.
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario {name!r} unknown; scenarios: {', '.join(SCENARIOS)}")
    if terrain is None:
        builder = {"sim1": _sim1_terrain, "sim2": _sim2_terrain, "reef": _reef_terrain}[name]
        terrain = builder(seed, resolution_m)
    path = transect((0.0, 0.0, altitude_m), (TRANSECT_LENGTH_M, 0.0, altitude_m), speed_m_s, frame_rate_hz)
    for pose in path:
        x, y, z = pose.map_from_base.translation_m
        if not bool(terrain.contains(x, y)):
            raise ValueError(f"the path at x={x:.2f}, y={y:.2f} leaves the terrain {terrain.extent_m}")
        ground = float(terrain.height_m(x, y))
        if ground >= z:
            raise ValueError(f"the vehicle at x={x:.2f} (h={z:.2f} m) would be below the terrain (h={ground:.2f} m)")
    return Scenario(name, seed, terrain, path)


def scenario_with_frames(name: str, seed: int, sim_config: SimConfig, frames: int | None) -> Scenario:
    """The named scenario along the config's path, cut to its first `frames` frames when given.

    Raises:
        ValueError: an unknown scenario or fewer than 2 frames.
    """
    scenario = make_scenario(
        name,
        seed,
        altitude_m=sim_config.altitude_m,
        speed_m_s=sim_config.speed_m_s,
        frame_rate_hz=sim_config.frame_rate_hz,
    )
    if frames is not None:
        if frames < 2:
            raise ValueError(f"--frames: need at least 2, got {frames}")
        scenario = replace(scenario, path=scenario.path[:frames])
    return scenario
