"""The underwater simulator: terrains (analytic and generated families), exact heightfield ray casting,
Jerlov water optics with lamps, caustics, fish and marine snow, vehicle paths with drifting pose estimates,
the seeded scenarios sim1 / sim2 / reef and the plan of the training datasets' frames."""

from reefmap.sim.analytic import (
    AnalyticTerrain,
    BommieTerrain,
    FlatTerrain,
    SineTerrain,
    SlopedTerrain,
    StepTerrain,
    SumTerrain,
    perfect_measurements,
)
from reefmap.sim.config import CameraConfig, SimConfig
from reefmap.sim.frames import SimFrame, simulate_scenario
from reefmap.sim.optics import OpticsConfig
from reefmap.sim.scenarios import SCENARIOS, Scenario, make_scenario
from reefmap.sim.terrain import Terrain, make_terrain

__all__ = [
    "SCENARIOS",
    "AnalyticTerrain",
    "BommieTerrain",
    "CameraConfig",
    "FlatTerrain",
    "OpticsConfig",
    "Scenario",
    "SimConfig",
    "SimFrame",
    "SineTerrain",
    "SlopedTerrain",
    "StepTerrain",
    "SumTerrain",
    "Terrain",
    "make_scenario",
    "make_terrain",
    "perfect_measurements",
    "simulate_scenario",
]
