"""Analytic terrains h(x, y) and perfect point measurements of them from a moving sensor.

These are the ground truth of the mapping tests and of the first `reefmap demo`: the heights are known in
closed form everywhere, so any map error is the mapper's.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from reefmap.geometry.transform import Transform

__all__ = [
    "AnalyticTerrain",
    "BommieTerrain",
    "FlatTerrain",
    "SineTerrain",
    "SlopedTerrain",
    "StepTerrain",
    "SumTerrain",
    "perfect_measurements",
]


class AnalyticTerrain(ABC):
    """A height function of the map-frame position; subclasses implement `height_m`."""

    @abstractmethod
    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        """Terrain height (metres, map frame, z up) at (x, y), broadcast."""

    def __add__(self, other: AnalyticTerrain) -> SumTerrain:
        return SumTerrain((self, other))


@dataclass(frozen=True)
class SumTerrain(AnalyticTerrain):
    """The sum of several terrains."""

    parts: tuple[AnalyticTerrain, ...]

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        return sum((p.height_m(x_m, y_m) for p in self.parts), start=np.zeros(np.broadcast(x_m, y_m).shape))


@dataclass(frozen=True)
class FlatTerrain(AnalyticTerrain):
    """h = level_m everywhere."""

    level_m: float = 0.0

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        return np.full(np.broadcast(x_m, y_m).shape, self.level_m, dtype=np.float64)


@dataclass(frozen=True)
class SlopedTerrain(AnalyticTerrain):
    """A plane h = level + slope_x x + slope_y y."""

    level_m: float = 0.0
    slope_x: float = 0.1
    slope_y: float = 0.0

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        return self.level_m + self.slope_x * x + self.slope_y * y


@dataclass(frozen=True)
class SineTerrain(AnalyticTerrain):
    """Undulations h = level + amplitude sin(2 pi x / wavelength_x) cos(2 pi y / wavelength_y)."""

    level_m: float = 0.0
    amplitude_m: float = 0.1
    wavelength_x_m: float = 2.0
    wavelength_y_m: float = 3.0

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        return self.level_m + self.amplitude_m * np.sin(2 * math.pi * x / self.wavelength_x_m) * np.cos(
            2 * math.pi * y / self.wavelength_y_m
        )


@dataclass(frozen=True)
class StepTerrain(AnalyticTerrain):
    """A step: h = low for x < edge_x, high for x >= edge_x."""

    low_m: float = 0.0
    high_m: float = 0.3
    edge_x_m: float = 2.0

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        x, _ = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        return np.where(x < self.edge_x_m, self.low_m, self.high_m)


@dataclass(frozen=True)
class BommieTerrain(AnalyticTerrain):
    """A smooth coral bommie: a Gaussian mound of height `peak_m` and std `radius_m` at the centre."""

    centre_x_m: float = 3.0
    centre_y_m: float = 0.8
    peak_m: float = 0.6
    radius_m: float = 0.4

    def height_m(self, x_m: ArrayLike, y_m: ArrayLike) -> NDArray[np.float64]:
        x, y = np.broadcast_arrays(np.asarray(x_m, dtype=np.float64), np.asarray(y_m, dtype=np.float64))
        r2 = (x - self.centre_x_m) ** 2 + (y - self.centre_y_m) ** 2
        return self.peak_m * np.exp(-0.5 * r2 / self.radius_m**2)


def perfect_measurements(
    terrain: AnalyticTerrain,
    map_from_sensor: Transform,
    rng: np.random.Generator,
    count: int,
    *,
    min_distance_m: float = 0.5,
    max_distance_m: float = 3.0,
    half_fov_rad: float = math.radians(40.0),
    std_m: float = 0.0,
) -> NDArray[np.float64]:
    """Points on the terrain inside a forward sensor's horizontal footprint.

    The footprint is the ground wedge ahead of the sensor: horizontal distance in [min, max] and bearing
    within +-half_fov of the sensor's forward axis (its optical z axis projected on the ground).

    Args:
        terrain: the truth.
        map_from_sensor: sensor pose (optical frame: z forward).
        rng: random generator (seeded by the caller).
        count: number of points.
        min_distance_m, max_distance_m, half_fov_rad: the footprint.
        std_m: Gaussian noise added to the heights (0 for perfect points).

    Returns:
        (count, 3) float64 map-frame points (x, y, h), metres.

    Raises:
        ValueError: non-positive count or an empty footprint.
    """
    if count <= 0:
        raise ValueError(f"count: must be positive, got {count}")
    if not 0 <= min_distance_m < max_distance_m or not 0 < half_fov_rad < math.pi:
        raise ValueError("perfect_measurements: empty footprint")
    forward = map_from_sensor.rotation[:, 2]
    heading = math.atan2(forward[1], forward[0])
    # Uniform over the wedge's area: radius ~ sqrt(uniform in [r0^2, r1^2]).
    radius = np.sqrt(rng.uniform(min_distance_m**2, max_distance_m**2, count))
    bearing = heading + rng.uniform(-half_fov_rad, half_fov_rad, count)
    x = map_from_sensor.translation_m[0] + radius * np.cos(bearing)
    y = map_from_sensor.translation_m[1] + radius * np.sin(bearing)
    h = terrain.height_m(x, y)
    if std_m > 0:
        h = h + rng.normal(0.0, std_m, count)
    return np.column_stack([x, y, h])
