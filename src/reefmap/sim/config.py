"""Simulator configuration (YAML-loadable through `reefmap.io.config`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.sim.navigation import DeadReckoningConfig
from reefmap.sim.optics import OpticsConfig
from reefmap.sim.trajectory import DriftConfig

__all__ = ["CameraConfig", "SimConfig"]


@dataclass(frozen=True)
class CameraConfig:
    """The forward camera (BlueROV2-like low-light camera behind a flat port)."""

    width_px: int = 512
    """Image width, pixels."""
    height_px: int = 384
    """Image height, pixels."""
    horizontal_fov_deg: float = 80.0
    """Horizontal field of view, degrees."""
    pitch_down_deg: float = 20.0
    """Downward tilt of the optical axis from the vehicle's forward axis, degrees."""
    mount_forward_m: float = 0.2
    """Camera position ahead of the vehicle's origin, metres."""
    stereo_baseline_m: float = 0.12
    """Baseline of the optional stereo pair (right camera to the right of the left), metres."""

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise ValueError(f"camera size must be at least 8x8 pixels, got {self.width_px}x{self.height_px}")
        if not 10.0 <= self.horizontal_fov_deg <= 170.0:
            raise ValueError(f"horizontal_fov_deg: must be in [10, 170], got {self.horizontal_fov_deg}")
        if not -90.0 < self.pitch_down_deg < 90.0:
            raise ValueError(f"pitch_down_deg: must be in (-90, 90), got {self.pitch_down_deg}")
        if not self.stereo_baseline_m > 0:
            raise ValueError(f"stereo_baseline_m: must be > 0, got {self.stereo_baseline_m}")

    def camera(self) -> PinholeCamera:
        """The pinhole model."""
        return PinholeCamera.from_fov(self.width_px, self.height_px, self.horizontal_fov_deg)

    def base_from_sensor(self) -> Transform:
        """Mounting: optical z forward and tilted down, optical x to the vehicle's right."""
        a = math.radians(self.pitch_down_deg)
        rotation = np.column_stack(
            [[0.0, -1.0, 0.0], [-math.sin(a), 0.0, -math.cos(a)], [math.cos(a), 0.0, -math.sin(a)]]
        )
        return Transform(rotation, np.array([self.mount_forward_m, 0.0, 0.0]))


@dataclass(frozen=True)
class SimConfig:
    """Everything a scenario run depends on besides the scenario's terrain and path."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    """The camera."""
    optics: OpticsConfig = field(default_factory=OpticsConfig)
    """Water, light and camera effects."""
    drift: DriftConfig = field(default_factory=DriftConfig)
    """Error growth of the estimated pose, as visual-inertial odometry drifts (used unless `nav` is set)."""
    nav: DeadReckoningConfig | None = None
    """The estimated pose dead-reckoned from a DVL, an AHRS and a pressure sensor instead
    (`reefmap.sim.navigation`; presets `--nav good|typical|poor`); None: the drifting estimate of `drift`."""
    altitude_m: float = 1.0
    """Vehicle height above the map origin's seabed level (h = 0), metres."""
    speed_m_s: float = 0.4
    """Vehicle speed along the path, m/s."""
    frame_rate_hz: float = 5.0
    """Camera frame rate, Hz."""
    max_range_m: float = 20.0
    """Rays are traced this far, metres."""
    coverage_range_m: float = 4.0
    """A truth cell counts as seen when a ray hit it within this range (the far edge of the far class)."""

    def __post_init__(self) -> None:
        if not self.altitude_m > 0:
            raise ValueError(f"altitude_m: must be > 0, got {self.altitude_m}")
        for name in ("speed_m_s", "frame_rate_hz", "max_range_m", "coverage_range_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive number, got {value}")
