"""`PipelineConfig`: everything `reefmap map` and the experiments need to turn frames into a map."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from reefmap.mapping.config import MapConfig
from reefmap.pipeline.motion_sensor import MotionSensorConfig, map_config_with_motion
from reefmap.pipeline.sensor_model import SensorModelConfig

__all__ = ["InputConfig", "PipelineConfig", "PoseNoiseConfig"]


@dataclass(frozen=True)
class PoseNoiseConfig:
    """The pose covariance assumed where a pose log or message has none (ArduSub sends none; ROS drivers
    often publish an all-zero covariance, which by ROS convention means "unknown")."""

    position_std_m: float = 0.05
    """Standard deviation of each position axis, metres."""
    attitude_std_deg: float = 0.5
    """Standard deviation of roll and pitch (gravity-referenced, small), degrees."""
    heading_std_deg: float = 2.0
    """Standard deviation of yaw (compass / gyro drift, larger), degrees."""

    def __post_init__(self) -> None:
        for name in ("position_std_m", "attitude_std_deg", "heading_std_deg"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"pose_noise.{name}: must be finite and > 0, got {value}")

    def covariance(self) -> np.ndarray:
        """(6, 6) diagonal covariance of (x, y, z, roll, pitch, yaw): m^2 and rad^2."""
        att, head = math.radians(self.attitude_std_deg), math.radians(self.heading_std_deg)
        return np.diag([self.position_std_m**2] * 3 + [att**2, att**2, head**2])


@dataclass(frozen=True)
class InputConfig:
    """How recorded poses and frames are read (`reefmap map` on image folders, pose logs and bags)."""

    pose_noise: PoseNoiseConfig = field(default_factory=PoseNoiseConfig)
    """Covariance used where the input gives none (or all zeros)."""
    max_pose_gap_s: float = 0.5
    """A frame between two pose samples further apart than this gets no pose (skipped, counted)."""
    base_from_sensor: tuple[tuple[float, ...], ...] | None = None
    """4x4 camera mounting (camera optical frame in the vehicle's base frame, x forward, y left, z up); None:
    from the bag's /tf_static, else the simulator's default mount (with a warning)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_pose_gap_s) and self.max_pose_gap_s > 0):
            raise ValueError(f"input.max_pose_gap_s: must be finite and > 0, got {self.max_pose_gap_s}")
        if self.base_from_sensor is not None and np.asarray(self.base_from_sensor, dtype=float).shape != (4, 4):
            raise ValueError("input.base_from_sensor: expected a 4x4 matrix (list of 4 rows)")


@dataclass(frozen=True)
class PipelineConfig:
    """Map, sensor-model, motion-sensor and input parameters (YAML: sections `map`, `sensor`, `motion` and
    `input`)."""

    map: MapConfig = field(default_factory=MapConfig)
    """Elevation-map parameters."""
    sensor: SensorModelConfig = field(default_factory=SensorModelConfig)
    """How class probabilities become height measurements."""
    motion: MotionSensorConfig = field(default_factory=MotionSensorConfig)
    """Height measurements from the camera's motion (on by default: the default mode; `enabled: false` for the
    class edges alone)."""
    input: InputConfig = field(default_factory=InputConfig)
    """Pose noise defaults and the camera mounting for recorded logs."""

    def resolved(self) -> PipelineConfig:
        """The configuration a `Pipeline` built from this one runs: the map with the motion sensor's confirmation
        (`map_config_with_motion`). Saving this one beside an output makes the file say what ran; building a
        pipeline from it again changes nothing (the confirmation only ever raises the map's own).

        Raises:
            Nothing beyond the configs' own checks.
        """
        return replace(self, map=map_config_with_motion(self.map, self.motion))
