"""Pinhole camera with OpenCV's plumb_bob distortion (k1, k2, p1, p2, k3).

Sensor (optical) frame: x right, y down, z forward, metres. Pixel coordinates (u, v) follow OpenCV:
u to the right, v down, the centre of the top-left pixel at (0, 0).

Distortion model (OpenCV `projectPoints`, ROS `plumb_bob`), on normalised coordinates (x, y) = (X/Z, Y/Z):
    r2 = x^2 + y^2, radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
    x_d = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    y_d = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx, v = fy y_d + cy
Undistortion inverts it by fixed-point iteration to convergence (`cv2.undistortPoints` with a tight
`criteria` gives the same answer; by default OpenCV stops after 5 iterations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PinholeCamera"]

_UNDISTORT_MAX_ITER = 100
_UNDISTORT_TOL = 1e-12


@dataclass(frozen=True)
class PinholeCamera:
    """A calibrated pinhole camera.

    Attributes:
        width_px, height_px: image size in pixels.
        fx_px, fy_px: focal lengths in pixels.
        cx_px, cy_px: principal point in pixels.
        distortion: (5,) plumb_bob coefficients (k1, k2, p1, p2, k3); zeros for none.
    """

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, float, float, float, float] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self) -> None:
        if int(self.width_px) <= 0 or int(self.height_px) <= 0:
            raise ValueError(f"PinholeCamera: image size must be positive, got {self.width_px}x{self.height_px}")
        for name in ("fx_px", "fy_px"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"PinholeCamera.{name}: must be a positive finite number, got {value}")
        for name in ("cx_px", "cy_px"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"PinholeCamera.{name}: must be finite")
        dist = tuple(float(d) for d in np.asarray(self.distortion, dtype=np.float64).reshape(-1))
        if len(dist) != 5 or not all(math.isfinite(d) for d in dist):
            raise ValueError(f"PinholeCamera.distortion: expected 5 finite values (k1 k2 p1 p2 k3), got {dist}")
        object.__setattr__(self, "width_px", int(self.width_px))
        object.__setattr__(self, "height_px", int(self.height_px))
        object.__setattr__(self, "distortion", dist)

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, horizontal_fov_deg: float) -> PinholeCamera:
        """An undistorted camera with square pixels, the principal point at the image centre.

        Raises:
            ValueError: if the field of view is not in (0, 180) degrees or the size is not positive.
        """
        if not 0.0 < horizontal_fov_deg < 180.0:
            raise ValueError(f"horizontal_fov_deg: must be in (0, 180), got {horizontal_fov_deg}")
        focal = 0.5 * width_px / math.tan(math.radians(horizontal_fov_deg) / 2.0)
        return cls(width_px, height_px, focal, focal, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    @property
    def horizontal_fov_deg(self) -> float:
        """The angle across the image's width, degrees, 2 atan(W / (2 fx)): the inverse of `from_fov` (for an
        undistorted camera with its principal point at the centre)."""
        return math.degrees(2.0 * math.atan(self.width_px / (2.0 * self.fx_px)))

    def scaled(self, width_px: int, height_px: int) -> PinholeCamera:
        """The same camera for the image resized to width_px x height_px (pixel centres map onto pixel
        centres: u' = (u + 0.5) s - 0.5); distortion is in normalised coordinates and stays.

        Raises:
            ValueError: a non-positive size or an aspect ratio more than 1 % off the camera's.
        """
        if width_px <= 0 or height_px <= 0:
            raise ValueError(f"PinholeCamera.scaled: size must be positive, got {width_px}x{height_px}")
        sx, sy = width_px / self.width_px, height_px / self.height_px
        if abs(sx / sy - 1.0) > 0.01:
            raise ValueError(
                f"cannot resize {self.width_px}x{self.height_px} images to {width_px}x{height_px}: "
                "the aspect ratio differs (crop the images or use a model trained for this camera)"
            )
        return PinholeCamera(
            width_px,
            height_px,
            self.fx_px * sx,
            self.fy_px * sy,
            (self.cx_px + 0.5) * sx - 0.5,
            (self.cy_px + 0.5) * sy - 0.5,
            self.distortion,
        )

    def cropped(self, x0_px: int, y0_px: int, width_px: int, height_px: int) -> PinholeCamera:
        """The same camera for the window of the image whose top-left pixel is (x0_px, y0_px): the principal
        point moves by the offset, the focal lengths and distortion stay.

        Raises:
            ValueError: a window that is empty or leaves the image.
        """
        x0, y0, w, h = int(x0_px), int(y0_px), int(width_px), int(height_px)
        if w <= 0 or h <= 0 or x0 < 0 or y0 < 0 or x0 + w > self.width_px or y0 + h > self.height_px:
            raise ValueError(
                f"PinholeCamera.cropped: window {w}x{h} at ({x0}, {y0}) is not inside the "
                f"{self.width_px}x{self.height_px} image"
            )
        return PinholeCamera(w, h, self.fx_px, self.fy_px, self.cx_px - x0, self.cy_px - y0, self.distortion)

    @property
    def intrinsic_matrix(self) -> NDArray[np.float64]:
        """(3, 3) K matrix."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def is_distorted(self) -> bool:
        """True if any distortion coefficient is non-zero."""
        return any(d != 0.0 for d in self.distortion)

    def distort_normalized(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Apply plumb_bob distortion to normalised coordinates (N, 2)."""
        k1, k2, p1, p2, k3 = self.distortion
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def project(self, points_sensor: ArrayLike) -> NDArray[np.float64]:
        """Pixel coordinates of points in the sensor frame.

        Args:
            points_sensor: (N, 3) metres, sensor frame; points with z <= 0 give NaN.

        Returns:
            (N, 2) float64 (u, v) in pixels.

        Raises:
            ValueError: if the input is not (N, 3).
        """
        p = np.asarray(points_sensor, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points_sensor: expected shape (N, 3), got {p.shape}")
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(p[:, 2] > 0, p[:, 2], np.nan)
            xy = p[:, :2] / z[:, None]
        xy_d = self.distort_normalized(xy)
        return np.column_stack([self.fx_px * xy_d[:, 0] + self.cx_px, self.fy_px * xy_d[:, 1] + self.cy_px])

    def undistort_normalized(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Normalised undistorted coordinates (x, y) = (X/Z, Y/Z) of pixels.

        Args:
            pixels: (N, 2) float (u, v) in pixels.

        Returns:
            (N, 2) float64.

        Raises:
            ValueError: if the input is not (N, 2).
        """
        uv = np.asarray(pixels, dtype=np.float64)
        if uv.ndim != 2 or uv.shape[1] != 2:
            raise ValueError(f"pixels: expected shape (N, 2), got {uv.shape}")
        xy_d = np.column_stack([(uv[:, 0] - self.cx_px) / self.fx_px, (uv[:, 1] - self.cy_px) / self.fy_px])
        if not self.is_distorted:
            return xy_d
        k1, k2, p1, p2, k3 = self.distortion
        xy = xy_d.copy()
        # Fixed-point iteration x = (x_d - tangential(x)) / radial(x), as OpenCV, but run to convergence.
        for _ in range(_UNDISTORT_MAX_ITER):
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            new = np.column_stack([(xy_d[:, 0] - dx) / radial, (xy_d[:, 1] - dy) / radial])
            step = np.nanmax(np.abs(new - xy)) if len(xy) else 0.0
            xy = new
            if step < _UNDISTORT_TOL:
                break
        return xy

    def rays(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Unit ray directions in the sensor frame through pixels (undistorted first).

        Args:
            pixels: (N, 2) (u, v) in pixels.

        Returns:
            (N, 3) float64 unit vectors, z > 0.

        Raises:
            ValueError: if the input is not (N, 2).
        """
        xy = self.undistort_normalized(pixels)
        rays = np.column_stack([xy, np.ones(len(xy))])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    @cached_property
    def pixel_rays(self) -> NDArray[np.float64]:
        """(H, W, 3) float64 unit ray of every pixel centre, sensor frame (computed once)."""
        v, u = np.mgrid[0 : self.height_px, 0 : self.width_px]
        pixels = np.column_stack([u.ravel(), v.ravel()]).astype(np.float64)
        out = self.rays(pixels).reshape(self.height_px, self.width_px, 3)
        out.flags.writeable = False
        return out
