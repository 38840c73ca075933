"""Height measurements from a range posterior per block: the network's classes as prior, the motion as evidence.

Per frame (docs/pipeline.md, "The posterior sensor"), on the cells of every `stride_blocks`-th sweep block of
each row and column:
1. the plane sweep of the frame against each earlier frame of `motion.sweep.lags_frames` that the stream
   holds (the oldest it holds while it holds none of them; none for the first frame), every hypothesis
   (`reefmap.ranging.motion.plane_sweep.sweep_scores`), each source's relative pose the step between them on the
   navigation's filtered track (`reefmap.geometry.steps`, the `tracked` pose `Pipeline` gives), refined from the images
   (`reefmap.ranging.motion.pose_refine`) and its length fused with the length its matches take on the live
   map's heights (`reefmap.ranging.motion.map_length`, through `map_heights`, which `Pipeline` sets);
2. the evidence: those sources' log likelihoods plus the previous frame's evidence carried into this frame
   with the relative pose and faded (`reefmap.ranging.motion.carry`), so that it accumulates for as long as
   a surface stays in view;
3. the posterior with the prior of this frame's class probabilities (block means), and its moments
   (`reefmap.ranging.motion.posterior`);
4. one measurement per cell, unless the surface is likely beyond `max_range_m` or absent (`max_far`), the
   range lies outside [the bins' minimum, `max_range_m`] or its standard deviation exceeds `max_relative_sd`
   of it (a stretch of the ray, not a point): the peak's range where the peak holds at least `min_peak_mass`
   of the posterior and of the evidence alone (the motion decided), with variance `peak_variance_gain` x the
   peak's own; elsewhere the posterior's mean and variance (the network's coarse range where the motion says
   nothing, the spread of several peaks where it cannot decide). Both get the variance the sources' relative
   poses give the range (`reefmap.ranging.motion.pose_range`, from the refined pose's covariance or, where
   the refinement is off or fell back, the navigation's prior): an error of a source's pose moves the whole
   curve.

A frame's carried evidence holds the evidence of up to 1 / (1 - decay) frames, and every frame sends its
measurements to the map, which fuses them as independent: the variance is multiplied by the number of frames
behind it (to the power `frame_correlation`), so that the map's variance after many frames is about the
posterior's, not a fraction of it.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from reefmap.config import require_count
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.steps import TrackedPose, step_covariance
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.pipeline.sensor_model import SensorMeasurements, check_probabilities
from reefmap.ranging.bins import RangeBins
from reefmap.ranging.motion.carry import carry_evidence
from reefmap.ranging.motion.map_length import (
    MAP_LENGTH_OUTCOMES,
    HeightLookup,
    MapLengthConfig,
    fuse_length,
    length_from_map,
)
from reefmap.ranging.motion.match_align import detail_image
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig, block_rays, grey_blocks, sweep_scores
from reefmap.ranging.motion.pose_range import pose_range_variance
from reefmap.ranging.motion.pose_refine import (
    FALLBACK_REASONS,
    PoseRefineConfig,
    PoseRefinement,
    detail_blocks,
    refine_relative_pose,
    source_windows,
)
from reefmap.ranging.motion.posterior import (
    PEAK_HALF_WIDTH,
    RangePosterior,
    RangePosteriorConfig,
    class_log_prior,
    range_posterior,
    sources_log_likelihood,
)

__all__ = ["PosteriorSensor", "PosteriorSensorConfig", "block_probabilities"]


@dataclass(frozen=True)
class PosteriorSensorConfig:
    """How the range posterior becomes measurements (YAML section `motion.posterior`)."""

    likelihood: RangePosteriorConfig = field(default_factory=RangePosteriorConfig)
    """Prior weight and score likelihood (`reefmap.ranging.motion.posterior`)."""
    refine: PoseRefineConfig = field(default_factory=PoseRefineConfig)
    """Each source's relative pose refined from the images before the sweep (`reefmap.ranging.motion.pose_refine`)."""
    decay: float = 0.8
    """Factor on the evidence carried from the previous frame, in [0, 1) (0: none carried)."""
    stride_blocks: int = 2
    """Measure every n-th block of each row and column."""
    max_far: float = 0.5
    """Largest probability that a measuring block's surface lies beyond `max_range_m` (or that there is none)."""
    min_peak_mass: float = 0.8
    """Least mass of the peak, in the posterior and in the evidence alone, for the peak to measure (the motion
    made it, not a flat band of the prior); elsewhere the posterior's mean and variance measure. At 0.5 the
    first frames' short baselines let wrong near peaks through at the start of a transect (docs/experiments.md)."""
    peak_variance_gain: float = 2.0
    """Factor on the peak's own variance (the curvature of a product of NCC curves is narrower than the
    spread of the peak's errors)."""
    frame_correlation: float = 1.0
    """How alike the evidence of consecutive frames is, in [0, 1]: the peak variance is multiplied by
    frames ** this (1: the carried evidence counts once in the map; 0: every frame's as independent)."""
    max_relative_sd: float = 0.25
    """Largest range standard deviation of a measurement, as a share of its range. A wider posterior is a
    stretch of the ray, not a point: its mean lands in a cell the surface may be far from (on a ray near the
    horizon, metres away at a height the linearised variance calls certain)."""

    def __post_init__(self) -> None:
        if not isinstance(self.likelihood, RangePosteriorConfig):
            raise ValueError(f"motion.posterior.likelihood: expected a RangePosteriorConfig, got {self.likelihood!r}")
        if not isinstance(self.refine, PoseRefineConfig):
            raise ValueError(f"motion.posterior.refine: expected a PoseRefineConfig, got {self.refine!r}")
        if not (math.isfinite(self.decay) and 0 <= self.decay < 1):
            raise ValueError(f"motion.posterior.decay: must lie in [0, 1), got {self.decay}")
        require_count("motion.posterior.stride_blocks", self.stride_blocks, 1)
        for name in ("max_far", "min_peak_mass"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 1):
                raise ValueError(f"motion.posterior.{name}: must lie in [0, 1], got {value}")
        if not (math.isfinite(self.peak_variance_gain) and self.peak_variance_gain > 0):
            raise ValueError(f"motion.posterior.peak_variance_gain: must be > 0, got {self.peak_variance_gain}")
        if not (math.isfinite(self.max_relative_sd) and self.max_relative_sd > 0):
            raise ValueError(f"motion.posterior.max_relative_sd: must be > 0, got {self.max_relative_sd}")


def block_probabilities(probabilities: NDArray, downsample: int, stride: int = 1) -> NDArray[np.float64]:
    """(C, ceil(H / s / stride), ceil(W / s / stride)) means of (C, H, W) class probabilities over the s x s
    blocks of every stride-th block from (0, 0) (NaN where any is NaN).

    Raises:
        ValueError: not 3-D, a size not divisible by `downsample`, or a stride under 1.
    """
    probs = np.asarray(probabilities)
    s = int(downsample)
    if probs.ndim != 3 or probs.shape[1] % s or probs.shape[2] % s:
        raise ValueError(f"probabilities: need (C, H, W) with H and W divisible by {s}, got {probs.shape}")
    if int(stride) != stride or stride < 1:
        raise ValueError(f"stride: must be a whole number >= 1, got {stride}")
    c, h, w = probs.shape
    step = s * stride
    rows, cols = -(-(h // s) // stride), -(-(w // s) // stride)
    # the s x s pixels of each chosen block, added as strided views (a reshape and mean costs 4x more here)
    total = np.zeros((c, rows, cols))
    for a in range(s):
        for b in range(s):
            total += probs[:, a::step, b::step][:, :rows, :cols]
    return total / (s * s)


class PosteriorSensor:
    """Keeps the last frames and the carried evidence; turns each new frame's posterior into measurements.

    Args:
        camera: calibrated camera of the frames.
        base_from_sensor: camera mounting.
        bins: the range classes of the probabilities (the prior).
        sweep: plane-sweep settings (its lags: the source frames).
        config: how the posterior measures.
        max_range_m: farthest range that measures, metres.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        base_from_sensor: Transform,
        bins: RangeBins,
        sweep: MotionStereoConfig,
        config: PosteriorSensorConfig,
        max_range_m: float,
    ) -> None:
        self.camera = camera
        self.base_from_sensor = base_from_sensor
        self.bins = bins
        self.sweep = sweep
        self.config = config
        self.max_range_m = max_range_m
        # (grey blocks, the refinement's detail images (`_details`), the `TrackedPose`, the ranged cells, the
        # refinement's `SourceWindows` once a reference prepared them) of the last kept frames: the sweeps' sources
        self._history: deque[tuple] = deque(maxlen=max(sweep.lags_frames))
        self._grid = block_rays(camera, sweep.downsample)
        stride = config.stride_blocks
        # the posterior lives on every stride-th block: the cells that measure
        self._cell_uv = self._grid[0][::stride, ::stride]
        self._cell_rays = self._grid[1][::stride, ::stride]
        self._hypotheses = sweep.hypotheses_m
        edges = np.asarray(bins.edges_m, dtype=np.float64)
        self._band_low = np.concatenate([[bins.min_range_m], edges])
        self._band_high = np.concatenate([edges, [np.inf]])
        self._evidence: NDArray[np.float64] | None = None
        self._frames: NDArray[np.float64] | None = None
        self._evidence_from: Transform | None = None
        self._pending: tuple | None = None
        self.last_posterior: RangePosterior | None = None
        """The posterior of the last measured frame (for figures and tests)."""
        self.refinements: dict[str, int] = dict.fromkeys(("refined", *FALLBACK_REASONS), 0)
        """Source relative poses of the kept frames by the refinement's outcome ("refined", or why the
        navigation's pose was kept)."""
        self._outcomes: list[str] = []
        self.map_lengths: dict[str, int] = dict.fromkeys(MAP_LENGTH_OUTCOMES, 0)
        """Refined source poses of the kept frames by what became of their length (`map_length`): "fused" with
        the live map's, or why the refined length was kept."""
        self._length_outcomes: list[str] = []
        self.fit_matches: dict[str, int] = {"kept": 0, "rejected": 0}
        """Matches of the kept frames' refined source poses: those the epipolar fit kept, and those it dropped as
        beyond `REJECT_Z` residual deviations (`PoseRefinement.rejected`: false matches)."""
        self._fit_matches: list[tuple[int, int]] = []
        self.map_heights: HeightLookup | None = None
        """The live map's heights, where the refined lengths are fused with the map's (`Pipeline` sets it; None:
        the refined lengths are kept)."""
        # (reference_from_source, covariance of its error) of each source of the frame being measured
        self._pose_errors: list[tuple[Transform, NDArray[np.float64]]] = []
        self.last_source_moves: dict[int, Transform] = {}
        """source_from_reference of each source (by its lag in kept frames) that the last measured frame was
        swept against: the refined relative pose, or the navigation's where the refinement fell back or is off."""
        self.last_refine_s = 0.0
        """Seconds the last measured frame spent refining its sources' relative poses."""

    def measure(
        self,
        image: NDArray[np.uint8],
        probabilities: NDArray,
        map_from_base: PoseWithCovariance,
        tracked: TrackedPose | None = None,
    ) -> SensorMeasurements:
        """Measurements of one frame (module docstring); the frame is kept only when `push` follows.

        Args:
            image: (H, W, 3) uint8 at the camera's size.
            probabilities: (C, H, W) class probabilities of the image.
            map_from_base: the vehicle pose with its covariance at the image time (places the measurements).
            tracked: the frame on the filtered track (`reefmap.geometry.steps`), whose steps to the sources the
                sweeps use; None: the navigation's own steps.

        Returns:
            `SensorMeasurements` (possibly empty); pixels_uv are the block centres rounded down.

        Raises:
            ValueError: an image or probabilities of the wrong shape.
        """
        img = np.asarray(image)
        size = (self.camera.height_px, self.camera.width_px, 3)
        if img.shape != size or img.dtype != np.uint8:
            raise ValueError(f"image: expected shape {size} uint8 (the camera's size), got {img.shape} {img.dtype}")
        probs = check_probabilities(probabilities, self.bins, self.camera)
        s = self.sweep.downsample
        map_from_sensor = map_from_base.transform @ self.base_from_sensor
        if tracked is None:
            tracked = TrackedPose.of_navigation(0, map_from_base)
        grey = grey_blocks(img, s)
        started = time.perf_counter()
        detail = self._details(img, grey)
        detail_s = time.perf_counter() - started
        evidence, frames = self._evidence_now(grey, detail, map_from_sensor, tracked)
        if self._outcomes:
            self.last_refine_s += detail_s
        stride = self.config.stride_blocks
        prior = class_log_prior(
            block_probabilities(probs, s, stride),
            self._band_low,
            self._band_high,
            self._hypotheses,
            self.config.likelihood,
        )
        posterior = range_posterior(prior, evidence, self._hypotheses, far_m=self.max_range_m)
        peak = self._peak_cells(posterior)
        ranged = self._ranged_cells(posterior, peak)
        self._pending = (image, grey, detail, evidence, frames, tracked, ranged)
        self.last_posterior = posterior
        return self._measurements(posterior, peak, frames, map_from_base)

    @property
    def ready(self) -> bool:
        """Always True: the first frame measures with its prior alone, the next ones with what the stream holds."""
        return True

    def push(
        self, image: NDArray[np.uint8], map_from_base: PoseWithCovariance, tracked: TrackedPose | None = None
    ) -> None:
        """Keep an accepted frame as a source for the frames after it, and its evidence as the one carried next
        (the pipeline calls this once the map took the frame: a refused frame leaves no trace). The frame keeps
        the poses `measure` had (`map_from_base` and `tracked` name the frame as the gated sensor's `push` does).

        Raises:
            ValueError: `image` (or a `tracked` pose given) is not the one last given to `measure` (its evidence
                would not match it).
        """
        pending = self._pending
        if pending is None or pending[0] is not image or (tracked is not None and pending[5] is not tracked):
            raise ValueError("PosteriorSensor.push: the frame must be the one last given to measure")
        _, grey, detail, evidence, frames, tracked, ranged = self._pending
        self._history.append((grey, detail, tracked, ranged, {}))
        for outcome in self._outcomes:
            self.refinements[outcome] += 1
        for kept, rejected in self._fit_matches:
            self.fit_matches["kept"] += kept
            self.fit_matches["rejected"] += rejected
        for outcome in self._length_outcomes:
            self.map_lengths[outcome] += 1
        self._evidence, self._frames, self._evidence_from = evidence, frames, self._track_from_sensor(tracked)
        self._pending = None

    def _details(
        self, image: NDArray[np.uint8], grey: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, NDArray[np.float32] | None]:
        """(the grey blocks' `detail_blocks`, the full-resolution `detail_image`) the refinement matches and aligns
        on; None for what it does not use."""
        refine = self.config.refine
        if not refine.enabled:
            return None, None
        blocks = detail_blocks(grey, refine.detail_sd_blocks)
        return blocks, detail_image(image, refine.align_detail_sd_px) if refine.align_half_px else None

    def _evidence_now(
        self, grey: NDArray[np.float64], detail: tuple, map_from_sensor: Transform, tracked: TrackedPose
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(K + 1, h, w) log evidence of this frame and (h, w) the frames it holds; the frame is at
        `map_from_sensor` in the map and `tracked` on the track its steps to the sources come from."""
        h, w = self._cell_rays.shape[:2]
        stride = self.config.stride_blocks
        k_count = len(self._hypotheses)
        # until the stream holds a lag, the oldest frame it holds is the source (the first frames' floor is
        # seen by them alone)
        held = len(self._history)
        lags = [lag for lag in self.sweep.lags_frames if lag <= held] or ([held] if held else [])
        self._outcomes = []
        self._length_outcomes = []
        self._fit_matches = []
        self._pose_errors = []
        self.last_refine_s = 0.0
        self.last_source_moves = {}
        if lags:
            sources = [self._history[-lag] for lag in lags]
            refined = [
                self._source_move(detail, source, map_from_sensor, tracked, lag)
                for source, lag in zip(sources, lags, strict=True)
            ]
            moves = [reference_from_source.inverse() for reference_from_source, _ in refined]
            self.last_source_moves = dict(zip(lags, moves, strict=True))
            self._pose_errors = refined
            scores, texture = sweep_scores(
                grey,
                [source[0] for source in sources],
                moves,
                self._grid[1],
                self._hypotheses,
                self.camera,
                self.sweep,
                stride=stride,
            )
            evidence = sources_log_likelihood(scores, texture, self.config.likelihood)
        else:
            evidence = np.zeros((k_count + 1, h, w))
        frames = np.ones((h, w))
        if self._evidence is not None and self.config.decay > 0:
            carried, carried_frames = carry_evidence(
                self._evidence,
                self._frames,
                self._evidence_from.inverse() @ self._track_from_sensor(tracked),
                self._cell_rays,
                self._hypotheses,
                self.camera,
                self.sweep.downsample * stride,
                (self.sweep.downsample - 1) / 2.0,
                self.config.decay,
            )
            evidence = evidence + carried
            frames = frames + carried_frames
        return evidence, frames

    def _source_move(
        self, detail: tuple, source: tuple, map_from_sensor: Transform, tracked: TrackedPose, lag: int
    ) -> tuple[Transform, NDArray[np.float64]]:
        """(reference_from_source, the (6, 6) covariance of its error) of one source: the track's step with the
        refinement's prior, refined from the frames' detail images (`_details`) where enabled."""
        _, (source_detail, source_full), source_tracked, (cells_uv, range_m), prepared = source
        nav = self._track_from_sensor(tracked).inverse() @ self._track_from_sensor(source_tracked)
        if not self.config.refine.enabled:
            return nav, self.config.refine.prior_covariance(nav.translation_m, lag)
        started = time.perf_counter()
        reference_detail, reference_full = detail
        if "windows" not in prepared:
            prepared["windows"] = source_windows(
                source_detail,
                cells_uv,
                range_m,
                self.camera,
                self.sweep.downsample,
                self.sweep.window_px,
                self.config.refine,
                self._grid[1],
            )
        result = refine_relative_pose(
            reference_detail,
            source_detail,
            cells_uv,
            range_m,
            nav,
            lag,
            self.camera,
            self.sweep.downsample,
            self.sweep.window_px,
            self.config.refine,
            self._grid[1],
            None if reference_full is None else (reference_full, source_full),
            prepared["windows"],
        )
        move, covariance = result.reference_from_source, result.covariance
        lengths = self.config.refine.map_length
        stepped = np.linalg.norm(result.reference_from_source.translation_m) > 0  # a hover has no length to fit
        if result.status == "refined" and stepped and lengths.enabled and self.map_heights is not None:
            growth_cov = step_covariance(tracked, source_tracked)
            move, covariance = self._map_length(result, map_from_sensor, growth_cov, lengths)
        self.last_refine_s += time.perf_counter() - started
        self._outcomes.append(result.status)
        if result.status == "refined":
            self._fit_matches.append((len(result.rays_source), result.rejected))
        return move, covariance

    def _map_length(
        self, result: PoseRefinement, map_from_sensor: Transform, growth_cov: NDArray, config: MapLengthConfig
    ) -> tuple[Transform, NDArray[np.float64]]:
        """A refined pose with its length fused with the live map's (`reefmap.ranging.motion.map_length`), and its
        covariance; the outcome is kept for `map_lengths`. The navigation's variance of the step's length is
        `growth_cov` along the step, the (3, 3) covariance of the track's step from the source to this frame
        (`reefmap.geometry.steps.step_covariance`); a navigation that reports no growth leaves the map's length
        out, a precise one lets it count for little."""
        t = result.reference_from_source.translation_m
        along = map_from_sensor.rotation @ (t / np.linalg.norm(t))
        navigation_var = float(along @ growth_cov @ along)
        if not navigation_var > 0:
            self._length_outcomes.append("navigation_certain")
            return result.reference_from_source, result.covariance
        fit = length_from_map(
            result.rays_source,
            result.rays_reference,
            result.reference_from_source,
            map_from_sensor,
            self.map_heights,
            config,
        )
        if fit.length_m is None:
            self._length_outcomes.append(fit.status)
            return result.reference_from_source, result.covariance
        move, covariance, fused = fuse_length(
            result.reference_from_source, result.covariance, fit.length_m, config, navigation_var
        )
        self._length_outcomes.append("fused" if fused else "gated")
        return move, covariance

    def _track_from_sensor(self, tracked: TrackedPose) -> Transform:
        return tracked.track_from_base @ self.base_from_sensor

    def _pose_variance(self, range_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """(h, w) range variance, m^2, that the errors of the sources' relative poses give the cells' ranges: each
        source's (`pose_range_variance`), combined as the variance of their inverse-variance mean with the errors
        fully correlated (the sources share the reference frame's pose error); 0 without sources."""
        if not self._pose_errors:
            return np.zeros(range_m.shape)
        rays = self._cell_rays.reshape(-1, 3)
        flat = np.where(np.isfinite(range_m), range_m, 1.0).reshape(-1)
        sds = np.stack([np.sqrt(pose_range_variance(rays, flat, pose, cov)) for pose, cov in self._pose_errors])
        finite = np.isfinite(sds)
        with np.errstate(divide="ignore", invalid="ignore"):
            weights = np.where(finite, 1.0 / sds**2, 0.0)
            total = weights.sum(axis=0)
            sd = np.where(total > 0, np.where(finite, weights * sds, 0.0).sum(axis=0) / total, np.inf)
        return (sd**2).reshape(range_m.shape)

    def _ranged_cells(
        self, posterior: RangePosterior, peak: NDArray[np.bool_]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(cells_uv (N, 2), range_m (N,)) of the cells whose peak measures (`_measurements`): where later frames
        look for this one's cells to refine their relative pose."""
        ranged = peak & (posterior.far <= self.config.max_far)
        return self._cell_uv[ranged], posterior.peak_range_m[ranged]

    def _peak_cells(self, posterior: RangePosterior) -> NDArray[np.bool_]:
        cfg = self.config
        peak_range = posterior.peak_range_m
        # a peak at the sweep's ends may be a surface beyond them, whose best match is the end itself
        inner = (peak_range > self._hypotheses[PEAK_HALF_WIDTH]) & (peak_range < self._hypotheses[-1 - PEAK_HALF_WIDTH])
        return inner & (posterior.peak_mass >= cfg.min_peak_mass) & (posterior.evidence_mass >= cfg.min_peak_mass)

    def _measurements(
        self,
        posterior: RangePosterior,
        peak: NDArray[np.bool_],
        frames: NDArray[np.float64],
        map_from_base: PoseWithCovariance,
    ) -> SensorMeasurements:
        cfg = self.config
        pixels_uv = self._cell_uv
        peak_range = posterior.peak_range_m
        inflation = frames**cfg.frame_correlation
        peak_var = cfg.peak_variance_gain * posterior.peak_var_m2
        rng = np.where(peak, peak_range, posterior.range_m)
        var = np.where(peak, peak_var, posterior.range_var_m2) * inflation + self._pose_variance(rng)
        with np.errstate(invalid="ignore"):
            keep = (
                (posterior.far <= cfg.max_far)
                & np.isfinite(rng)
                & np.isfinite(var)
                & (var <= (cfg.max_relative_sd * rng) ** 2)
                & (rng >= self.bins.min_range_m)
                & (rng <= self.max_range_m)
            )
        return SensorMeasurements.along_rays(
            self.camera, pixels_uv[keep], rng[keep], var[keep], map_from_base, self.base_from_sensor
        )
