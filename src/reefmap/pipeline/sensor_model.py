"""Sensor model: class probabilities of one image -> height measurements in the map frame (docs/architecture.md §5).

Which pixels measure (`pixels`):
- "top_edge" (the paper): scanning each column upward, the last pixel of a run of class c before a farther
  class starts. Only there is the range known to cross the class's far edge; inside a region it is not.
- "all": every pixel of a non-free class (many more points, most of them only bounded by their class).

Which range a measuring pixel gets (`range_source`):
- "mean" (the paper): mu = sum_i r_i P_i at the pixel. At a boundary the probabilities split between the two
  classes, so mu sits about half a bin beyond the true edge (2.5 m at the near/mid edge, which is at 2 m).
- "far_edge": the far edge of the pixel's most likely class (2, 3 or 4 m), where the top-edge pixel's true
  range is when the classifier is right. The edge lies between the top-edge pixel (nearer than the edge) and
  the pixel above it (beyond it), so in top-edge mode the point goes along the ray half a pixel up, through
  the boundary between the two; along the pixel's own ray a flat floor's points would all land up to one
  pixel's range step beyond the edge, i.e. below the floor.
The variance is always range_moments' var = sum_i (r_i - mu)^2 P_i: it measures how much the classifier
doubts the pixel, the quantity that must widen the bounds.

No measurement comes from free-space pixels, from ranges below the bins' minimum range, or from pixels whose
probabilities are not finite. Points are back-projected along the calibrated (undistorted) pixel rays and
turned into heights with `height_measurements` (pose rotation covariance included).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, fields, replace
from typing import Literal

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import uniform_filter

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.pipeline.measurement import height_measurements
from reefmap.ranging.bins import RangeBins, range_moments
from reefmap.ranging.edges import top_edge_mask

__all__ = [
    "PIXEL_MODES",
    "RANGE_SOURCES",
    "SensorMeasurements",
    "SensorModel",
    "SensorModelConfig",
    "check_pose",
    "check_probabilities",
    "labels_of",
    "top_edge_mask",
]

PixelMode = Literal["top_edge", "all"]
RangeSource = Literal["mean", "far_edge"]
PIXEL_MODES: tuple[str, ...] = typing.get_args(PixelMode)
RANGE_SOURCES: tuple[str, ...] = typing.get_args(RangeSource)


@dataclass(frozen=True)
class SensorModelConfig:
    """How class probabilities become measurements."""

    pixels: PixelMode = "top_edge"
    """Which pixels measure: "top_edge" (the paper) or "all" (every non-free pixel)."""
    range_source: RangeSource = "far_edge"
    """The range of a measuring pixel: "mean" (mu, the paper) or "far_edge" (far edge of its argmax class).
    far_edge is the default: it beats the paper's mode on sim1 and sim2 (docs/results.md)."""
    skip_occlusion_edges: bool = True
    """Top-edge mode: measure only where a class meets the next one (near -> mid, mid -> far, far -> free);
    a jump over a class marks an occlusion boundary, whose range the class edges do not give."""
    smoothing_px: int = 1
    """Average the class probabilities over a square of this many pixels before labelling (1 = off): a
    classifier's speckle makes spurious class runs, each of which would add false edges."""
    column_stride_px: int = 1
    """Use every n-th image column (fewer points per frame)."""
    all_pixels_stride_px: int = 4
    """In "all" mode, use every n-th row and column (a 512x384 image has ~200,000 pixels)."""

    def __post_init__(self) -> None:
        if self.pixels not in PIXEL_MODES:
            raise ValueError(f"pixels: {self.pixels!r} unknown; use one of {', '.join(PIXEL_MODES)}")
        if self.range_source not in RANGE_SOURCES:
            raise ValueError(f"range_source: {self.range_source!r} unknown; use one of {', '.join(RANGE_SOURCES)}")
        if self.column_stride_px < 1 or self.all_pixels_stride_px < 1 or self.smoothing_px < 1:
            raise ValueError("column_stride_px, all_pixels_stride_px and smoothing_px must be >= 1")


@dataclass(frozen=True)
class SensorMeasurements:
    """One frame's measurements.

    Attributes:
        pixels_uv: (N, 2) int pixel (column, row) of each measurement.
        range_m: (N,) range along the pixel ray, metres.
        range_var_m2: (N,) its variance, m^2.
        points_sensor: (N, 3) metres, sensor frame.
        points_map: (N, 3) metres, map frame.
        height_var_m2: (N,) height variance, m^2.
    """

    pixels_uv: NDArray[np.int64]
    range_m: NDArray[np.float64]
    range_var_m2: NDArray[np.float64]
    points_sensor: NDArray[np.float64]
    points_map: NDArray[np.float64]
    height_var_m2: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.range_m)

    @classmethod
    def empty(cls) -> SensorMeasurements:
        """No measurements."""
        return cls(
            pixels_uv=np.zeros((0, 2), dtype=np.int64),
            range_m=np.zeros(0),
            range_var_m2=np.zeros(0),
            points_sensor=np.zeros((0, 3)),
            points_map=np.zeros((0, 3)),
            height_var_m2=np.zeros(0),
        )

    @classmethod
    def along_rays(
        cls,
        camera: PinholeCamera,
        pixels_uv: NDArray,
        range_m: NDArray,
        range_var_m2: NDArray,
        map_from_base: PoseWithCovariance,
        base_from_sensor: Transform,
    ) -> SensorMeasurements:
        """Measurements at ranges along the rays of (N, 2) sub-pixel (column, row) positions (the motion
        sensors' block centres; `pixels_uv` keeps them rounded down).

        Raises:
            ValueError: as `height_measurements`.
        """
        uv = np.asarray(pixels_uv, dtype=np.float64)
        if not len(uv):
            return cls.empty()
        points_sensor = camera.rays(uv) * np.asarray(range_m)[:, None]
        points_map, height_var = height_measurements(points_sensor, range_var_m2, map_from_base, base_from_sensor)
        return cls(
            pixels_uv=np.floor(uv).astype(np.int64),
            range_m=np.asarray(range_m, dtype=np.float64),
            range_var_m2=np.asarray(range_var_m2, dtype=np.float64),
            points_sensor=points_sensor,
            points_map=points_map,
            height_var_m2=height_var,
        )

    def scaled_variance(self, gain: float) -> SensorMeasurements:
        """The same measurements with their range and height variances multiplied by `gain` (>= 0)."""
        return replace(self, range_var_m2=self.range_var_m2 * gain, height_var_m2=self.height_var_m2 * gain)

    def concatenate(self, other: SensorMeasurements) -> SensorMeasurements:
        """These measurements followed by `other`'s."""
        return SensorMeasurements(
            *(np.concatenate([getattr(self, f.name), getattr(other, f.name)]) for f in fields(self))
        )

    def subset(self, keep: NDArray[np.bool_]) -> SensorMeasurements:
        """The measurements where the (N,) bool mask `keep` is True.

        Raises:
            ValueError: a mask of another length.
        """
        mask = np.asarray(keep, dtype=bool)
        if mask.shape != (len(self),):
            raise ValueError(f"keep: expected shape ({len(self)},), got {mask.shape}")
        return SensorMeasurements(*(getattr(self, f.name)[mask] for f in fields(self)))


@numba.njit(cache=True, error_model="numpy")
def _labels(probs: NDArray) -> NDArray[np.int8]:  # pragma: no cover - compiled
    classes, rows, cols = probs.shape
    out = np.empty((rows, cols), dtype=np.int8)
    for r in range(rows):
        for c in range(cols):
            best = -1
            best_p = -np.inf
            for k in range(classes):
                p = probs[k, r, c]
                if not np.isfinite(p):
                    best = -1
                    break
                if p > best_p:  # first maximum wins, as np.argmax
                    best_p = p
                    best = k
            out[r, c] = best
    return out


def check_probabilities(probabilities: NDArray, bins: RangeBins, camera: PinholeCamera) -> NDArray:
    """`probabilities` as an array, checked to be (C, H, W): the bins' class count and the camera's size.

    Raises:
        ValueError: naming probabilities and both shapes, for any other shape.
    """
    probs = np.asarray(probabilities)
    expected = (bins.num_classes, camera.height_px, camera.width_px)
    if probs.shape != expected:
        raise ValueError(f"probabilities: expected shape {expected} (classes, rows, cols), got {probs.shape}")
    return probs


def check_pose(map_from_base: object) -> PoseWithCovariance:
    """`map_from_base` itself, checked to be a pose with its covariance.

    Raises:
        ValueError: naming map_from_base, for anything else (a bare Transform, say).
    """
    if not isinstance(map_from_base, PoseWithCovariance):
        raise ValueError(f"map_from_base: expected a PoseWithCovariance, got {type(map_from_base).__name__}")
    return map_from_base


def labels_of(probabilities: NDArray) -> NDArray[np.int8]:
    """(H, W) int8 most likely class of (C, H, W) probabilities; -1 where any probability is not finite.

    Raises:
        ValueError: if the input is not 3-D.
    """
    probs = np.asarray(probabilities)
    if probs.ndim != 3:
        raise ValueError(f"probabilities: expected (C, H, W), got shape {probs.shape}")
    if probs.dtype not in (np.float32, np.float64):
        probs = probs.astype(np.float32)
    return _labels(np.ascontiguousarray(probs))


class SensorModel:
    """Turns class probabilities into map-frame height measurements for one camera.

    Args:
        camera: calibrated camera (the probabilities' size must equal its image size).
        base_from_sensor: camera mounting on the vehicle.
        bins: range classes of the probabilities.
        config: pixel and range modes.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        base_from_sensor: Transform,
        bins: RangeBins | None = None,
        config: SensorModelConfig | None = None,
    ) -> None:
        self.camera = camera
        self.base_from_sensor = base_from_sensor
        self.bins = bins or RangeBins()
        self.config = config or SensorModelConfig()
        self._far_edges = np.asarray(self.bins.class_ranges_m, dtype=np.float64)
        self._boundary_rays: NDArray[np.float64] | None = None

    @property
    def boundary_rays(self) -> NDArray[np.float64]:
        """(H, W, 3) unit rays through (u, v - 0.5): the boundary between each pixel and the one above."""
        if self._boundary_rays is None:
            v, u = np.mgrid[0 : self.camera.height_px, 0 : self.camera.width_px]
            pixels = np.column_stack([u.ravel(), v.ravel() - 0.5]).astype(np.float64)
            self._boundary_rays = self.camera.rays(pixels).reshape(self.camera.height_px, self.camera.width_px, 3)
        return self._boundary_rays

    def measurement_pixels(self, labels: NDArray) -> NDArray[np.bool_]:
        """(H, W) bool mask of the measuring pixels of a label image (negative = unknown pixel)."""
        cfg = self.config
        free = self.bins.free_class
        if cfg.pixels == "top_edge":
            mask = top_edge_mask(labels, free, cfg.skip_occlusion_edges)
        else:
            mask = np.zeros(labels.shape, dtype=bool)
            s = cfg.all_pixels_stride_px
            mask[::s, ::s] = (labels[::s, ::s] >= 0) & (labels[::s, ::s] < free)
        if cfg.column_stride_px > 1:
            keep = np.zeros(labels.shape[1], dtype=bool)
            keep[:: cfg.column_stride_px] = True
            mask &= keep[None, :]
        return mask

    def measure(self, probabilities: NDArray, map_from_base: PoseWithCovariance) -> SensorMeasurements:
        """Measurements of one frame.

        Args:
            probabilities: (C, H, W) class probabilities, C = the bins' class count, H x W the camera's size.
            map_from_base: the vehicle pose with its 6x6 covariance at the image time.

        Returns:
            `SensorMeasurements` (possibly empty).

        Raises:
            ValueError: probabilities of the wrong shape, or a pose that is not a PoseWithCovariance.
        """
        probs = check_probabilities(probabilities, self.bins, self.camera)
        check_pose(map_from_base)
        if self.config.smoothing_px > 1:
            finite = np.all(np.isfinite(probs), axis=0)
            size = self.config.smoothing_px
            probs = uniform_filter(np.where(finite, probs, 0.0), size=(1, size, size), mode="nearest")
            # a window average next to unknown pixels is normalised by its known part
            weight = uniform_filter(finite.astype(probs.dtype), size=(size, size), mode="nearest")
            with np.errstate(invalid="ignore", divide="ignore"):
                probs = np.where(finite, probs / weight, np.nan)
        labels = labels_of(probs)
        rows, cols = np.nonzero(self.measurement_pixels(labels))
        p = probs[:, rows, cols].astype(np.float64)
        mu, var = range_moments(p, self.bins)
        rng = self._far_edges[labels[rows, cols]] if self.config.range_source == "far_edge" else mu
        keep = np.isfinite(rng) & np.isfinite(var) & (rng >= self.bins.min_range_m)
        rows, cols, rng, var = rows[keep], cols[keep], rng[keep], np.maximum(var[keep], 0.0)
        at_boundary = self.config.pixels == "top_edge" and self.config.range_source == "far_edge"
        rays = (self.boundary_rays if at_boundary else self.camera.pixel_rays)[rows, cols]
        points_sensor = rays * rng[:, None]
        if len(rng):
            points_map, height_var = height_measurements(points_sensor, var, map_from_base, self.base_from_sensor)
        else:
            points_map, height_var = np.zeros((0, 3)), np.zeros(0)
        return SensorMeasurements(
            pixels_uv=np.column_stack([cols, rows]).astype(np.int64),
            range_m=rng,
            range_var_m2=var,
            points_sensor=points_sensor,
            points_map=points_map,
            height_var_m2=height_var,
        )
