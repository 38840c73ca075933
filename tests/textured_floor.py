"""A camera over a flat, textured floor, rendered analytically: frames with known ranges for motion tests."""

from __future__ import annotations

import numpy as np

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform

CAMERA = PinholeCamera.from_fov(128, 96, 80.0)
# The camera 1 m above a flat floor z = 0, looking along +x pitched 22 degrees down (x right, y down, z ahead).
PITCH_RAD = np.radians(22.0)


def map_from_sensor(x_m: float) -> Transform:
    c, s = np.cos(PITCH_RAD), np.sin(PITCH_RAD)
    forward = np.array([c, 0.0, -s])
    right = np.array([0.0, -1.0, 0.0])
    down = np.cross(forward, right)
    return Transform(np.column_stack([right, down, forward]), np.array([x_m, 0.0, 1.0]))


# Sixteen plane waves of 10-40 cm wavelength at fixed random headings: detail at every range the tests see (a
# smooth pattern is locally a ramp, which a window matches equally well at many shifts).
_WAVES = np.random.default_rng(7).uniform([15.0, 0.0, 0.0], [60.0, np.pi, 2 * np.pi], size=(16, 3))


def texture(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A non-repeating floor pattern in [0, 1]."""
    value = np.zeros_like(x)
    for wavenumber, heading, phase in _WAVES:
        value += np.sin(wavenumber * (np.cos(heading) * x + np.sin(heading) * y) + phase)
    return np.clip(0.5 + 0.1 * value, 0.0, 1.0)


def render(map_from_sensor: Transform, gain: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 image of the textured floor and (H, W) true range (inf above the horizon)."""
    rays_map = CAMERA.pixel_rays.reshape(-1, 3) @ map_from_sensor.rotation.T
    origin = map_from_sensor.translation_m
    with np.errstate(divide="ignore", invalid="ignore"):
        range_m = np.where(rays_map[:, 2] < -1e-6, -origin[2] / rays_map[:, 2], np.inf)
    hit = origin + rays_map * np.where(np.isfinite(range_m), range_m, 0.0)[:, None]
    grey = np.where(np.isfinite(range_m), texture(hit[:, 0], hit[:, 1]), 0.0) * gain
    image = np.repeat(np.clip(grey * 255.0 + 0.5, 0, 255).astype(np.uint8)[:, None], 3, axis=1)
    return image.reshape(CAMERA.height_px, CAMERA.width_px, 3), range_m.reshape(CAMERA.height_px, CAMERA.width_px)
