"""Height measurements from the camera's motion: plane-sweep ranges, gated by the range classes.

`reefmap.ranging.motion.plane_sweep` ranges a frame against earlier frames of the stream with the poses the
pipeline is given. On the sim2 swell these ranges follow the relief that every trained classifier flattens
(docs/ranging.md, "Range from motion"), but they are only kept where the frames match, they err more with
range, and a drifting relative pose scales them. So a range becomes a measurement only where:

- it is nearer than `max_range_m` (its error grows with the square of the range, as a stereo pair's);
- the sweeps against each source frame agree within `lag_agreement` of the range (two lags with independent
  pose errors and lighting rarely agree on a false match);
- it lies within `class_margin_m` of the band of the pixel's most likely class (the network vetoes a match
  that puts near floor in the open water, or the reverse);
- it agrees with the median of its kept neighbours within `neighbour_agreement` (a false match is mostly a
  lone one).

Its range variance is (range_sd_per_m2 * r^2)^2; heights and their variances follow with the pose covariance
as for the class measurements (`height_measurements`). Until the stream holds the longest lag there is no
sweep: no measurements (or the class measurements, with `classes_until_ready`). Skipped frames do not become
sources.
"""

from __future__ import annotations

import math
import typing
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from reefmap.config import require_count
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.steps import StepFilterConfig, TrackedPose
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.posterior_sensor import PosteriorSensorConfig
from reefmap.pipeline.sensor_model import SensorMeasurements, check_probabilities, labels_of
from reefmap.ranging.bins import RangeBins
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig, block_rays, grey_blocks, sweep_blocks

__all__ = [
    "MOTION_MODES",
    "MotionSensor",
    "MotionSensorConfig",
    "gated_motion_config",
    "map_config_with_motion",
    "neighbours_agree",
]

MotionMode = Literal["posterior", "gated"]
MOTION_MODES: tuple[str, ...] = typing.get_args(MotionMode)


def neighbours_agree(range_m: NDArray, agreement: float, min_neighbours: int) -> NDArray[np.bool_]:
    """(h, w) bool: finite ranges with at least `min_neighbours` finite ones among their 8 neighbours, whose
    median they match within `agreement` times the range.

    Args:
        range_m: (h, w) ranges, metres, NaN where there is none.
        agreement: allowed difference as a share of the range.
        min_neighbours: least number of finite neighbours (0 .. 8; 0 keeps a lone range).

    Raises:
        ValueError: if range_m is not 2-D.
    """
    r = np.asarray(range_m, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"range_m: expected (h, w), got shape {r.shape}")
    h, w = r.shape
    padded = np.pad(r, 1, constant_values=np.nan)
    neighbours = np.stack(
        [padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    )
    count = np.sum(np.isfinite(neighbours), axis=0)
    finite = np.isfinite(r)
    if min_neighbours == 0:
        lone = finite & (count == 0)
    else:
        lone = np.zeros_like(finite)
    enough = finite & (count >= max(min_neighbours, 1))
    median = np.full_like(r, np.nan)
    if np.any(enough):
        median[enough] = np.nanmedian(neighbours[:, enough], axis=0)
    with np.errstate(invalid="ignore"):
        agree = enough & (np.abs(r - median) <= agreement * r)
    return agree | lone


@dataclass(frozen=True)
class MotionSensorConfig:
    """Whether and how the camera's motion gives measurements (YAML section `motion`)."""

    enabled: bool = True
    """Measure from the camera's motion (with the classes). On by default (docs/results.md); off, the class
    edges measure (`sensor`), which needs no frame history and costs a fraction of the time."""
    mode: MotionMode = "posterior"
    """"posterior" (the default): a range posterior per block, the classes as its prior and the sweep's score
    curves as evidence (`reefmap.pipeline.posterior_sensor`, section `posterior`); "gated": the sweep's best
    ranges where they pass the tests below (this module; `gated_motion_config()` holds its settings)."""
    posterior: PosteriorSensorConfig = field(default_factory=PosteriorSensorConfig)
    """The posterior mode's settings."""
    sweep: MotionStereoConfig = field(default_factory=lambda: MotionStereoConfig(max_range_m=6.0, hypotheses=40))
    """Plane-sweep settings (lags in accepted frames; the hypotheses reach past `max_range_m` and the free
    class's 4 m edge, so that the posterior can tell far floor from open water). A `sweep` section in YAML
    changes only the fields it names."""
    steps: StepFilterConfig = field(default_factory=StepFilterConfig)
    """How the navigation's steps between the frames the sweeps compare are filtered (`reefmap.geometry.steps`;
    both modes)."""
    max_range_m: float = 3.0
    """Farthest range that measures, metres."""
    lag_agreement: float = 0.05
    """Gated mode: largest spread of the lags' ranges, as a share of the range (with one lag: not used)."""
    class_margin_m: float = 0.3
    """Gated mode: how far outside its most likely class's range band a range may lie, metres."""
    range_sd_per_m2: float = 0.025
    """Gated mode: range standard deviation at 1 m, metres; it grows with the square of the range."""
    neighbour_agreement: float = 0.05
    """Gated mode: largest difference from the median of the kept ranges of the 8 neighbouring blocks, as a share of the
    range: a false match is mostly a lone one."""
    min_neighbours: int = 6
    """Gated mode: least number of kept neighbouring blocks (of 8) of a kept range."""
    classes_beyond_m: float = float("inf")
    """Once the sweep measures, also take the class measurements with a range beyond this (metres; inf: none),
    their variances multiplied by `class_variance_gain`: the map then covers what the sweep does not reach,
    and where both measure, the sweep's smaller variance dominates."""
    class_variance_gain: float = 10.0
    """Factor on the variances of those class measurements (>= 1)."""
    classes_until_ready: bool = False
    """Gated mode: measure from the classes until the stream holds the longest lag (False: no measurements then; the
    class edges' bias would stay in the cells the first frames see, against the sweep's ranges)."""
    confirm_scans: int = 1
    """While the sweep measures, the map shows a cell only once this many scans support it, or an agreeing cell
    of another scan lies within `confirm_radius_cells` (the map's `min_support_scans` is raised to this,
    `reefmap.mapping.support`). 1 (the default): every measured cell shows; the gated mode takes 2 (a false
    match that passed its gates is mostly one frame's); the posterior needs none (its evidence is already that
    of several frames). The class edges need none either (their cells move with the vehicle, so another scan
    rarely confirms them: on short runs they lost most of their cells)."""
    confirm_radius_cells: int = 0
    """Neighbourhood of the confirmation, cells (the map's `support_radius_cells` is raised to this): two frames
    rarely put points on the same 2 cm cell."""

    def __post_init__(self) -> None:
        if self.mode not in MOTION_MODES:
            raise ValueError(f"motion.mode: {self.mode!r} unknown; use one of {', '.join(MOTION_MODES)}")
        if not isinstance(self.steps, StepFilterConfig):
            raise ValueError(f"motion.steps: expected a StepFilterConfig, got {type(self.steps).__name__}")
        if not isinstance(self.sweep, MotionStereoConfig):
            raise ValueError(f"motion.sweep: expected a MotionStereoConfig, got {type(self.sweep).__name__}")
        if math.isnan(self.classes_beyond_m) or self.classes_beyond_m < 0:
            raise ValueError(f"motion.classes_beyond_m: must be >= 0 (inf: none), got {self.classes_beyond_m}")
        if not (math.isfinite(self.class_variance_gain) and self.class_variance_gain >= 1):
            raise ValueError(f"motion.class_variance_gain: must be finite and >= 1, got {self.class_variance_gain}")
        require_count("motion.confirm_scans", self.confirm_scans, 1)
        require_count("motion.confirm_radius_cells", self.confirm_radius_cells, 0)
        if not (0 <= self.min_neighbours <= 8):
            raise ValueError(f"motion.min_neighbours: must be in 0 .. 8, got {self.min_neighbours}")
        for name in ("max_range_m", "lag_agreement", "class_margin_m", "range_sd_per_m2", "neighbour_agreement"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"motion.{name}: must be finite and >= 0, got {value}")
        if self.max_range_m <= self.sweep.min_range_m or self.range_sd_per_m2 <= 0:
            raise ValueError(
                f"motion: max_range_m ({self.max_range_m}) must exceed sweep.min_range_m "
                f"({self.sweep.min_range_m}) and range_sd_per_m2 must be > 0"
            )


def gated_motion_config() -> MotionSensorConfig:
    """The gated mode with the settings it was tuned with (docs/results.md, row "gated"): measurements within
    2.5 m, a sweep to 4 m in 32 hypotheses, and the map's confirmation by a second frame within 2 cells."""
    return MotionSensorConfig(
        mode="gated",
        sweep=MotionStereoConfig(max_range_m=4.0, hypotheses=32),
        max_range_m=2.5,
        confirm_scans=2,
        confirm_radius_cells=2,
    )


def map_config_with_motion(map_config: MapConfig, motion_config: MotionSensorConfig | None) -> MapConfig:
    """The map parameters a stream mapped with `motion_config` uses: with the motion sensor on, the map's
    confirmation raised to the sensor's (`MotionSensorConfig.confirm_scans`, `confirm_radius_cells`); a map
    asking for more keeps its own. Off (or None): `map_config` as given.

    Raises:
        Nothing beyond MapConfig's own checks (both configs are valid by construction).
    """
    if motion_config is None or not motion_config.enabled:
        return map_config
    return replace(
        map_config,
        min_support_scans=max(map_config.min_support_scans, motion_config.confirm_scans),
        support_radius_cells=max(map_config.support_radius_cells, motion_config.confirm_radius_cells),
    )


class MotionSensor:
    """Keeps the last frames of the stream and turns each new frame's sweep into measurements.

    Args:
        camera: calibrated camera of the frames.
        base_from_sensor: camera mounting.
        bins: the range classes of the probabilities that gate the ranges.
        config: settings (`enabled` is the pipeline's business; this class always sweeps).
    """

    def __init__(
        self, camera: PinholeCamera, base_from_sensor: Transform, bins: RangeBins, config: MotionSensorConfig
    ) -> None:
        self.camera = camera
        self.base_from_sensor = base_from_sensor
        self.bins = bins
        self.config = config
        # grey blocks of the kept frames (each frame's are made once, when it is measured or pushed)
        self._history: deque[tuple[NDArray[np.float64], Transform]] = deque(maxlen=max(config.sweep.lags_frames))
        self._grid = block_rays(camera, config.sweep.downsample)
        self._last_grey: tuple[NDArray[np.uint8], NDArray[np.float64]] | None = None
        edges = np.asarray(bins.edges_m, dtype=np.float64)
        self._band_low = np.concatenate([[bins.min_range_m], edges])
        self._band_high = np.concatenate([edges, [np.inf]])

    @property
    def ready(self) -> bool:
        """Whether the stream holds the longest lag, so that the next frame can be swept."""
        return len(self._history) == self._history.maxlen

    def push(
        self, image: NDArray[np.uint8], map_from_base: PoseWithCovariance, tracked: TrackedPose | None = None
    ) -> None:
        """Keep an accepted frame as a source for the frames after it, at its pose on the filtered track
        (`reefmap.geometry.steps`; None: the navigation's pose)."""
        track_from_base = map_from_base.transform if tracked is None else tracked.track_from_base
        self._history.append((self._grey(image), track_from_base @ self.base_from_sensor))

    def _grey(self, image: NDArray[np.uint8]) -> NDArray[np.float64]:
        # `measure` and then `push` of one frame make its grey blocks once (the image itself is held, so that
        # the identity test cannot match a later frame)
        if self._last_grey is not None and self._last_grey[0] is image:
            return self._last_grey[1]
        grey = grey_blocks(image, self.config.sweep.downsample)
        self._last_grey = (image, grey)
        return grey

    def measure(
        self,
        image: NDArray[np.uint8],
        probabilities: NDArray,
        map_from_base: PoseWithCovariance,
        tracked: TrackedPose | None = None,
    ) -> SensorMeasurements:
        """Measurements of one frame from its sweep against the kept frames (see the module docstring).

        Args:
            image: (H, W, 3) uint8 at the camera's size.
            probabilities: (C, H, W) class probabilities of the image.
            map_from_base: the vehicle pose with its covariance at the image time (places the measurements).
            tracked: the frame on the filtered track (`reefmap.geometry.steps`), whose steps to the kept frames
                the sweeps use; None: the navigation's own steps.

        Returns:
            `SensorMeasurements` (possibly empty); pixels_uv are the block centres rounded down.

        Raises:
            RuntimeError: if the stream does not hold the longest lag yet (`ready` is False).
            ValueError: an image or probabilities of the wrong shape.
        """
        if not self.ready:
            raise RuntimeError("MotionSensor.measure: the stream does not hold the longest lag yet")
        cfg = self.config
        sweep_cfg = cfg.sweep
        probs = check_probabilities(probabilities, self.bins, self.camera)
        track_from_base = map_from_base.transform if tracked is None else tracked.track_from_base
        track_from_sensor = track_from_base @ self.base_from_sensor
        s = sweep_cfg.downsample
        h, w = self.camera.height_px // s, self.camera.width_px // s
        # The class of the pixel at (or just up-left of) each block centre gates its range.
        centre = (s - 1) // 2
        labels = labels_of(probs)[centre::s, centre::s][:h, :w]
        known = labels >= 0
        safe = np.where(known, labels, 0)
        low = self._band_low[safe] - cfg.class_margin_m
        high = self._band_high[safe] + cfg.class_margin_m
        # blocks whose class the gate would veto at every range the sweep may keep are not swept at all
        active = known & (low <= cfg.max_range_m)
        img = np.asarray(image)
        size = (self.camera.height_px, self.camera.width_px, 3)
        if img.shape != size:
            raise ValueError(f"image: expected shape {size} (the camera's size), got {img.shape}")
        grey = self._grey(img)
        sweeps = []
        for lag in sweep_cfg.lags_frames:
            source_grey, track_from_source = self._history[-lag]
            move = track_from_source.inverse() @ track_from_sensor
            sweeps.append(
                sweep_blocks(grey, [source_grey], [move], self.camera, sweep_cfg, active=active, grid=self._grid)
            )
        ranges = np.stack([sw.range_m for sw in sweeps])
        with np.errstate(invalid="ignore"):
            range_m = np.mean(ranges, axis=0)
            spread = np.max(ranges, axis=0) - np.min(ranges, axis=0)
            keep = active & np.isfinite(range_m) & (range_m <= cfg.max_range_m)
            if len(sweeps) > 1:
                keep &= spread <= cfg.lag_agreement * range_m
            keep &= (range_m >= low) & (range_m <= high) & (range_m >= self.bins.min_range_m)
        pixels_uv = self._grid[0]
        keep &= neighbours_agree(np.where(keep, range_m, np.nan), cfg.neighbour_agreement, cfg.min_neighbours)
        rng = range_m[keep]
        uv = pixels_uv[keep]
        range_var = (cfg.range_sd_per_m2 * rng * rng) ** 2
        return SensorMeasurements.along_rays(self.camera, uv, rng, range_var, map_from_base, self.base_from_sensor)
