"""Simulation: analytic terrains and perfect measurements (the full underwater simulator builds on this)."""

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
