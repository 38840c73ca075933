"""`Pipeline`: camera frames with poses in, a probabilistic elevation map out (docs/architecture.md §1).

Per frame: range estimation (class probabilities) -> sensor model (height measurements) -> elevation mapper
(motion update, window move, Kalman update). With the motion sensor on (`MotionSensorConfig.enabled`), the
height measurements come from a plane sweep against earlier accepted frames, gated by the classes, once the
stream holds the longest lag (`reefmap.pipeline.motion_sensor`). The same object serves a live stream and a
recorded log: frames are pushed one at a time in time order. A frame with bad input (wrong image size, NaN
pose, a covariance that is not positive semi-definite, a stamp not after the previous one) is skipped with a
warning and counted; it never changes the map.
"""

from __future__ import annotations

import inspect
import logging
import math
import time
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.steps import StepFilter, StepFilterConfig
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.grid import GridMap
from reefmap.mapping.mapper import ElevationMapper
from reefmap.pipeline.blas_threads import one_blas_thread
from reefmap.pipeline.motion_sensor import MotionSensor, MotionSensorConfig, map_config_with_motion
from reefmap.pipeline.posterior_sensor import PosteriorSensor
from reefmap.pipeline.sensor_model import (
    SensorMeasurements,
    SensorModel,
    SensorModelConfig,
    check_probabilities,
)
from reefmap.ranging.bins import RangeBins

__all__ = ["FrameResult", "Pipeline", "ProbabilityEstimator", "probabilities_of"]

logger = logging.getLogger(__name__)


class ProbabilityEstimator(Protocol):
    """What the pipeline needs of a range estimator (`reefmap.ranging.RangeEstimator` is one)."""

    bins: RangeBins

    def probabilities(self, images: NDArray) -> NDArray[np.float32]:
        """(N, C, H, W) class probabilities of (H, W, 3) / (N, H, W, 3) uint8 images. An estimator whose
        `probabilities` also takes a `camera` (as `RangeEstimator`'s, for its lens term) is given the pipeline's."""
        ...


def probabilities_of(estimator: ProbabilityEstimator, images: NDArray, camera: PinholeCamera) -> NDArray[np.float32]:
    """`estimator.probabilities(images)`, given the camera where the estimator takes one.

    Raises:
        ValueError: as the estimator's `probabilities`.
    """
    if _takes_camera(estimator):
        return estimator.probabilities(images, camera=camera)
    return estimator.probabilities(images)


def _takes_camera(estimator: ProbabilityEstimator) -> bool:
    try:
        return "camera" in inspect.signature(estimator.probabilities).parameters
    except (TypeError, ValueError):  # a callable without a readable signature: the plain protocol
        return False


@dataclass(frozen=True)
class FrameResult:
    """Per-frame statistics.

    Attributes:
        stamp_ns: the frame's time.
        accepted: False when the frame was skipped (then `reason` says why).
        measurements: height measurements sent to the map.
        fused_cells: cells whose height this frame updated.
        inference_s, sensor_s, mapping_s: time of each stage, seconds.
        reason: why a frame was skipped, else "".
    """

    stamp_ns: int
    accepted: bool
    measurements: int = 0
    fused_cells: int = 0
    inference_s: float = 0.0
    sensor_s: float = 0.0
    mapping_s: float = 0.0
    reason: str = ""


class Pipeline:
    """Frames to map.

    Args:
        estimator: class probabilities of images (None: only `process_probabilities` can be used, e.g. with
            oracle or stereo labels).
        camera: calibration of the images.
        base_from_sensor: camera mounting.
        map_config: elevation-map parameters (with the motion sensor on, its confirmation raised to the sensor's:
            `map_config_with_motion`; `map_config` below tells what the map uses).
        sensor_config: sensor-model modes.
        bins: range classes (default: the estimator's, else the paper's).
        motion_config: measurements from the camera's motion (`PipelineConfig().motion`, what the commands map
            with, has it on); None: none, the class edges measure every frame.
    """

    def __init__(
        self,
        estimator: ProbabilityEstimator | None,
        camera: PinholeCamera,
        base_from_sensor: Transform,
        map_config: MapConfig | None = None,
        sensor_config: SensorModelConfig | None = None,
        bins: RangeBins | None = None,
        motion_config: MotionSensorConfig | None = None,
    ) -> None:
        self.estimator = estimator
        self.camera = camera
        self.bins = bins or (estimator.bins if estimator is not None else RangeBins())
        self.base_from_sensor = base_from_sensor
        self.sensor = SensorModel(camera, base_from_sensor, self.bins, sensor_config)
        # the motion sensor's lone false matches need the map's confirmation by another frame
        self.mapper = ElevationMapper(map_config_with_motion(map_config or MapConfig(), motion_config))
        enabled = motion_config is not None and motion_config.enabled
        self.motion_config = motion_config if enabled else None
        """The motion sensor's settings (None when it is off)."""
        self.motion = _motion_sensor(camera, base_from_sensor, self.bins, motion_config) if enabled else None
        self.steps = StepFilter(motion_config.steps if enabled else StepFilterConfig(enabled=False))
        """The navigation's steps filtered for the motion sensor's sweeps (`reefmap.geometry.steps`; off with the
        motion sensor)."""
        if isinstance(self.motion, PosteriorSensor):
            self.motion.map_heights = self._map_heights
        self.frames_accepted = 0
        self.frames_motion_measured = 0
        """Accepted frames whose measurements came from the motion sensor."""
        self.frames_skipped = 0
        self.last_measurements: SensorMeasurements | None = None
        self.last_probabilities: NDArray[np.float32] | None = None
        """(C, H, W) class probabilities of the last image given to `process` (for visualisation)."""

    @property
    def map_config(self) -> MapConfig:
        """The map's parameters."""
        return self.mapper.config

    @property
    def map_lengths(self) -> dict[str, int]:
        """The posterior sensor's refined source poses of the accepted frames by what became of their length
        ("fused" with the live map's, or why the refined one was kept; `reefmap.ranging.motion.map_length`);
        empty for the other sensors."""
        return dict(getattr(self.motion, "map_lengths", {}))

    def _map_heights(self, xy_m: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The live window's surface heights and their variances (`ElevationMap.surface_heights`), the lookup the
        posterior sensor fuses the refined lengths with."""
        return self.mapper.map.surface_heights(xy_m)

    @property
    def fit_matches(self) -> dict[str, int]:
        """The posterior sensor's matches behind the accepted frames' refined source poses: "kept" by the epipolar
        fit, "rejected" by it as false (`PosteriorSensor.fit_matches`); empty for the other sensors."""
        return dict(getattr(self.motion, "fit_matches", {}))

    @property
    def step_restarts(self) -> dict[str, int]:
        """Accepted frames whose navigation step restarted the step filter's velocity, by reason ("gap", "jump",
        "fix"; `reefmap.geometry.steps`); empty when the motion sensor or the filter is off."""
        if not self.steps.config.enabled:
            return {}
        return dict(self.steps.restarts)

    @property
    def pose_refinements(self) -> dict[str, int]:
        """The posterior sensor's source relative poses of the accepted frames by the refinement's outcome
        ("refined", or the reason the navigation's pose was kept; `reefmap.ranging.motion.pose_refine`); empty
        for the other sensors."""
        return dict(getattr(self.motion, "refinements", {}))

    def process(self, image: NDArray, stamp_ns: int, pose: PoseWithCovariance) -> FrameResult:
        """Estimate ranges in one image and fuse them into the map (skipping a bad frame).

        Args:
            image: (H, W, 3) uint8 RGB at the camera's size.
            stamp_ns: image time, integer nanoseconds, after the previous frame's.
            pose: map_from_base at the image time with its 6x6 covariance.

        Returns:
            `FrameResult`; `accepted` is False for a skipped frame.

        Raises:
            RuntimeError: if the pipeline has no estimator.
        """
        if self.estimator is None:
            raise RuntimeError("Pipeline.process: no estimator; use process_probabilities")
        with one_blas_thread():
            return self._process(image, stamp_ns, pose)

    def _process(self, image: NDArray, stamp_ns: int, pose: PoseWithCovariance) -> FrameResult:
        started = time.perf_counter()
        img = np.asarray(image)
        expected = (self.camera.height_px, self.camera.width_px, 3)
        if img.shape != expected or img.dtype != np.uint8:
            return self._skip(stamp_ns, f"image: expected {expected} uint8, got {img.shape} {img.dtype}")
        try:
            self.mapper.check_frame(stamp_ns, pose)  # the stamp and the pose, before any work
        except ValueError as exc:
            return self._skip(stamp_ns, str(exc))
        try:
            probabilities = probabilities_of(self.estimator, img, self.camera)[0]
        except ValueError as exc:
            return self._skip(stamp_ns, f"image: {exc}")
        inference_s = time.perf_counter() - started
        self.last_probabilities = probabilities
        result = self._process_probabilities(probabilities, stamp_ns, pose, img)
        return replace(result, inference_s=inference_s)

    def process_probabilities(
        self, probabilities: NDArray, stamp_ns: int, pose: PoseWithCovariance, image: NDArray | None = None
    ) -> FrameResult:
        """Fuse one frame's class probabilities (C, H, W) into the map (skipping a bad frame).

        Args:
            probabilities: (C, H, W) class probabilities at the camera's size.
            stamp_ns: image time, integer nanoseconds, after the previous frame's.
            pose: map_from_base at the image time with its 6x6 covariance.
            image: (H, W, 3) uint8, the frame itself: needed with the motion sensor on, else unused.

        Returns:
            `FrameResult`; `accepted` is False for a skipped frame.
        """
        with one_blas_thread():
            return self._process_probabilities(probabilities, stamp_ns, pose, image)

    def _process_probabilities(
        self, probabilities: NDArray, stamp_ns: int, pose: PoseWithCovariance, image: NDArray | None
    ) -> FrameResult:
        started = time.perf_counter()
        img = None
        if self.motion is not None:
            img = None if image is None else np.asarray(image)
            expected = (self.camera.height_px, self.camera.width_px, 3)
            if img is None or img.shape != expected or img.dtype != np.uint8:
                got = "none" if img is None else f"{img.shape} {img.dtype}"
                return self._skip(stamp_ns, f"image: the motion sensor needs the frame, {expected} uint8; got {got}")
        from_motion = self.motion is not None and self.motion.ready
        try:
            self.mapper.check_frame(stamp_ns, pose)  # the stamp and the pose, before any work
            tracked = self.steps.propose(stamp_ns, pose) if self.motion is not None else None
            if from_motion:
                measurements = self.motion.measure(img, probabilities, pose, tracked)
                beyond = self.motion_config.classes_beyond_m
                if math.isfinite(beyond):
                    classes = self.sensor.measure(probabilities, pose)
                    far = classes.subset(classes.range_m > beyond).scaled_variance(
                        self.motion_config.class_variance_gain
                    )
                    measurements = measurements.concatenate(far)
            elif self.motion is not None and not self.motion_config.classes_until_ready:
                # the warm-up: nothing to measure, but a frame with bad probabilities is still refused
                check_probabilities(probabilities, self.bins, self.camera)
                measurements = SensorMeasurements.empty()
            else:
                measurements = self.sensor.measure(probabilities, pose)
        except ValueError as exc:
            return self._skip(stamp_ns, str(exc))
        sensor_s = time.perf_counter() - started
        try:
            stats = self.mapper.process(
                stamp_ns,
                pose,
                measurements.points_map,
                measurements.height_var_m2,
                sensor_origin_m=(pose.transform @ self.sensor.base_from_sensor).translation_m,
                range_std_m=np.sqrt(measurements.range_var_m2),
            )
        except ValueError as exc:
            return self._skip(stamp_ns, str(exc))
        self.frames_accepted += 1
        if self.motion is not None:
            # only accepted frames become sources: a skipped one may carry a bad pose
            self.steps.accept(tracked)
            self.motion.push(img, pose, tracked)
            self.frames_motion_measured += int(from_motion)
        self.last_measurements = measurements
        return FrameResult(
            stamp_ns=int(stamp_ns),
            accepted=True,
            measurements=len(measurements),
            fused_cells=stats.update.fused,
            sensor_s=sensor_s,
            mapping_s=time.perf_counter() - started - sensor_s,
        )

    def fused(self) -> GridMap:
        """The robot-centric window fused now: elevation, lower_bound, upper_bound (see `ElevationMap.fused`)."""
        return self.mapper.fused()

    def fused_dive(self) -> GridMap:
        """The whole dive fused now, the window included (`ElevationMapper.fused_dive`; the window alone when
        `MapConfig.dive_map` is off).

        Raises:
            ValueError: nothing mapped yet.
        """
        return self.mapper.fused_dive()

    def _skip(self, stamp_ns: object, reason: str) -> FrameResult:
        self.frames_skipped += 1
        logger.warning("frame at stamp %s skipped: %s", stamp_ns, reason)
        stamp = int(stamp_ns) if isinstance(stamp_ns, int | np.integer) else -1
        return FrameResult(stamp_ns=stamp, accepted=False, reason=reason)


def _motion_sensor(
    camera: PinholeCamera, base_from_sensor: Transform, bins: RangeBins, config: MotionSensorConfig
) -> MotionSensor | PosteriorSensor:
    if config.mode == "posterior":
        return PosteriorSensor(camera, base_from_sensor, bins, config.sweep, config.posterior, config.max_range_m)
    return MotionSensor(camera, base_from_sensor, bins, config)
