"""From range estimates to map measurements (DESIGN §5)."""

from reefmap.pipeline.measurement import height_jacobians, height_measurements

__all__ = ["height_jacobians", "height_measurements"]
