"""`PipelineConfig`: everything `reefmap map` and the experiments need to turn frames into a map."""

from __future__ import annotations

from dataclasses import dataclass, field

from reefmap.mapping.config import MapConfig
from reefmap.pipeline.sensor_model import SensorModelConfig

__all__ = ["PipelineConfig"]


@dataclass(frozen=True)
class PipelineConfig:
    """Map and sensor-model parameters (YAML: sections `map` and `sensor`)."""

    map: MapConfig = field(default_factory=MapConfig)
    """Elevation-map parameters."""
    sensor: SensorModelConfig = field(default_factory=SensorModelConfig)
    """How class probabilities become height measurements."""
