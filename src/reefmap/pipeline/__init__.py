"""From range estimates to map measurements and the streaming mapper (docs/architecture.md §1, §5)."""

from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.measurement import height_jacobians, height_measurements
from reefmap.pipeline.pipeline import FrameResult, Pipeline
from reefmap.pipeline.sensor_model import SensorModel, SensorModelConfig, top_edge_mask

__all__ = [
    "FrameResult",
    "Pipeline",
    "PipelineConfig",
    "SensorModel",
    "SensorModelConfig",
    "height_jacobians",
    "height_measurements",
    "top_edge_mask",
]
