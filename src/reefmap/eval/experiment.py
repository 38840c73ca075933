"""The paper's simulation experiments: simulate a scenario once, map it several ways, score every map.

A variant fixes where the class probabilities come from (`labels`: the range network, the true range classes
("oracle", separating classifier error from mapping error) or binned stereo ranges), which pose the mapper gets
(`pose`: the drifting estimate or the truth) and the sensor-model modes. All variants see the same rendered
frames; the network runs once per frame for all the variants that use it.
"""

from __future__ import annotations

import logging
import time
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from reefmap.eval.against_truth import TrueTerrain, score_against_truth
from reefmap.eval.truth import TruthGrid
from reefmap.geometry.transform import PoseWithCovariance
from reefmap.mapping.config import MapConfig
from reefmap.mapping.grid import GridMap
from reefmap.pipeline.motion_sensor import MotionSensorConfig, gated_motion_config
from reefmap.pipeline.pipeline import Pipeline, ProbabilityEstimator, probabilities_of
from reefmap.pipeline.sensor_model import SensorModelConfig
from reefmap.ranging.bins import RangeBins, labels_from_range
from reefmap.sim.color_cast import blue_green_cast
from reefmap.sim.config import SimConfig
from reefmap.sim.frames import CoverageAccumulator, SimFrame, simulate_scenario
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.scenarios import Scenario

__all__ = [
    "LABEL_SOURCES",
    "POSE_SOURCES",
    "ExperimentResult",
    "Variant",
    "VariantResult",
    "default_variants",
    "experiment_map_config",
    "experiment_variants",
    "one_hot",
    "run_experiment",
    "without_pose_refinement",
]

logger = logging.getLogger(__name__)

LabelSource = Literal["model", "oracle", "stereo"]
PoseSource = Literal["estimated", "true"]
LABEL_SOURCES: tuple[str, ...] = typing.get_args(LabelSource)
POSE_SOURCES: tuple[str, ...] = typing.get_args(PoseSource)
# The true-pose variants get a covariance this small (a zero covariance would say "exactly known", which the
# mapper accepts, but a tiny positive one keeps every variant on the same code path).
TRUE_POSE_VARIANCE = 1e-12

# The label source of the color_cast variants: the network on the cast frames.
CAST_SOURCE = "model_cast"

StereoRanges = Callable[[NDArray[np.uint8], NDArray[np.uint8]], NDArray[np.float32]]


@dataclass(frozen=True)
class Variant:
    """One way of mapping the scenario."""

    name: str
    """Row name in the results."""
    labels: LabelSource = "model"
    """Class probabilities from "model", "oracle" (true classes) or "stereo" (binned stereo ranges)."""
    pose: PoseSource = "estimated"
    """Poses given to the mapper: "estimated" (drifting, with covariance) or "true"."""
    sensor: SensorModelConfig = field(default_factory=SensorModelConfig)
    """Sensor-model modes."""
    visibility_cleanup: bool = True
    """Clear cells that rays passed below (MapConfig.visibility_cleanup)."""
    motion: MotionSensorConfig = field(default_factory=lambda: MotionSensorConfig(enabled=False))
    """Measurements from the camera's motion (`MotionSensorConfig.enabled`, off unless asked), gated by the
    variant's labels."""
    color_cast: bool = False
    """Map from the frames with the strong blue-green cast of real water (`reefmap.sim.color_cast`): the
    network and the sweep both see the cast images (needs labels "model")."""

    def __post_init__(self) -> None:
        if self.labels not in LABEL_SOURCES:
            raise ValueError(f"variant {self.name}: labels {self.labels!r} unknown; use {', '.join(LABEL_SOURCES)}")
        if self.pose not in POSE_SOURCES:
            raise ValueError(f"variant {self.name}: pose {self.pose!r} unknown; use {', '.join(POSE_SOURCES)}")
        if self.color_cast and self.labels != "model":
            raise ValueError(f"variant {self.name}: color_cast needs labels 'model', got {self.labels!r}")

    @property
    def source(self) -> str:
        """The key of the variant's class probabilities among a frame's label sources."""
        return CAST_SOURCE if self.color_cast else self.labels


def default_variants(stereo: bool = True) -> list[Variant]:
    """The rows of docs/results.md: the paper's mode, each alternative, oracle labels, true pose, stereo.

    "default" is `SensorModelConfig()` with `MotionSensorConfig()`, the mode reefmap maps with unless told
    otherwise: a range posterior per block, the classes as prior and the camera's motion as evidence;
    "color_cast" is the same on frames with the blue-green cast of real water, "default_no_refine" the same
    with the navigation's relative poses as given (no refinement from the images). "gated" is the gated motion
    sensor (`gated_motion_config()`: the sweep's best ranges where they pass its tests, the class edges gate).
    "classes" is the class edges alone, and the variants named classes_* and far_edge / paper* / all_pixels /
    oracle* measure from the class edges too.
    """
    paper = SensorModelConfig(pixels="top_edge", range_source="mean", skip_occlusion_edges=False)
    edges = SensorModelConfig()
    motion = MotionSensorConfig()
    variants = [
        Variant("paper", sensor=paper),
        Variant("paper_skip_occlusions", sensor=SensorModelConfig(range_source="mean", skip_occlusion_edges=True)),
        Variant("far_edge", sensor=SensorModelConfig(range_source="far_edge", skip_occlusion_edges=False)),
        Variant("default", sensor=edges, motion=motion),
        Variant("default_no_cleanup", sensor=edges, motion=motion, visibility_cleanup=False),
        Variant("default_true_pose", pose="true", sensor=edges, motion=motion),
        Variant("default_no_refine", sensor=edges, motion=without_pose_refinement(motion)),
        Variant("color_cast", sensor=edges, motion=motion, color_cast=True),
        Variant("gated", sensor=edges, motion=gated_motion_config()),
        Variant("classes", sensor=edges),
        Variant("classes_no_cleanup", sensor=edges, visibility_cleanup=False),
        Variant("classes_smoothed", sensor=replace(edges, smoothing_px=5)),
        Variant("all_pixels", sensor=SensorModelConfig(pixels="all", range_source="mean")),
        Variant("paper_true_pose", pose="true", sensor=paper),
        Variant("classes_true_pose", pose="true", sensor=edges),
        Variant("oracle_paper", labels="oracle", sensor=paper),
        Variant("oracle", labels="oracle", sensor=edges),
        Variant("oracle_true_pose", labels="oracle", pose="true", sensor=edges),
        Variant("oracle_no_cleanup", labels="oracle", sensor=edges, visibility_cleanup=False),
    ]
    if stereo:
        variants.append(Variant("stereo_sgbm", labels="stereo", sensor=edges))
    return variants


def without_pose_refinement(motion: MotionSensorConfig) -> MotionSensorConfig:
    """`motion` with the posterior sensor's relative pose refinement off (the navigation's poses as given)."""
    posterior = motion.posterior
    return replace(motion, posterior=replace(posterior, refine=replace(posterior.refine, enabled=False)))


def experiment_variants(
    sensor: SensorModelConfig,
    motion: MotionSensorConfig,
    visibility_cleanup: bool,
    names: Sequence[str] | None = None,
) -> list[Variant]:
    """`default_variants` with the default one and its variants (default_no_cleanup, default_true_pose,
    default_no_refine, color_cast) running the given sensor, motion and cleanup settings, so that each compares
    with the default as it runs; with `names`, only those (and always the default).

    Raises:
        ValueError: an unknown variant name.
    """
    given = {
        "default": motion,
        "default_no_cleanup": motion,
        "default_true_pose": motion,
        "color_cast": motion,
        "default_no_refine": without_pose_refinement(motion),
    }
    chosen = [
        replace(
            v,
            sensor=sensor,
            motion=given[v.name],
            visibility_cleanup=visibility_cleanup and v.visibility_cleanup,
        )
        if v.name in given
        else v
        for v in default_variants()
    ]
    if names:
        known = {v.name for v in chosen}
        unknown = sorted(set(names) - known)
        if unknown:
            raise ValueError(f"--variants: unknown {', '.join(unknown)}; known: {', '.join(sorted(known))}")
        chosen = [v for v in chosen if v.name in names or v.name == "default"]
    return chosen


def experiment_map_config(base: MapConfig | None = None, transect_length_m: float = 12.0) -> MapConfig:
    """A window that keeps the whole transect and what the camera sees beyond it (scoring needs all of it).

    The map stays robot-centric (it moves with the vehicle and takes the motion update); it is only long
    enough that no observed cell of the transect scrolls out before the end.
    """
    base = base or MapConfig()
    length_x = 2.0 * (transect_length_m + 1.0)
    return replace(base, length_m=(max(base.length_m[0], length_x), max(base.length_m[1], 8.0)))


def one_hot(labels: NDArray, num_classes: int) -> NDArray[np.float32]:
    """(C, H, W) float32 probabilities that are 1 for each pixel's label (NaN where the label is invalid)."""
    lab = np.asarray(labels)
    probs = (np.arange(num_classes)[:, None, None] == lab[None]).astype(np.float32)
    probs[:, lab >= num_classes] = np.nan
    return probs


@dataclass
class VariantResult:
    """A variant's map and scores."""

    variant: Variant
    pipeline: Pipeline
    fused: GridMap | None = None
    truth: TruthGrid | None = None
    metrics: dict = field(default_factory=dict)
    wall_s: float = 0.0


@dataclass
class ExperimentResult:
    """All variants of one scenario run, plus a few frames kept for figures."""

    scenario: Scenario
    variants: list[VariantResult]
    frames: int
    sample_frames: list[tuple[SimFrame, NDArray[np.float32]]]
    timings_s: dict[str, float]

    def metrics(self) -> dict:
        """{variant name: metrics} in run order."""
        return {r.variant.name: r.metrics for r in self.variants}


def run_experiment(
    scenario: Scenario,
    sim_config: SimConfig,
    estimator: ProbabilityEstimator | None,
    variants: Sequence[Variant],
    map_config: MapConfig | None = None,
    *,
    stereo_ranges: StereoRanges | None = None,
    bins: RangeBins | None = None,
    sample_frame_indices: Sequence[int] = (),
    progress: bool = True,
) -> ExperimentResult:
    """Simulate `scenario`, map it with every variant, score each against the truth.

    Args:
        scenario: terrain and path.
        sim_config: simulator settings (camera, optics, drift).
        estimator: the range network (needed by "model" variants).
        variants: the ways to map.
        map_config: map parameters (default: `experiment_map_config()`).
        stereo_ranges: (left, right) -> (H, W) range image, metres, NaN where unknown; needed by "stereo".
        bins: range classes (default: the estimator's, else the paper's).
        sample_frame_indices: frames whose image and model probabilities are kept for figures.
        progress: show a progress bar.

    Returns:
        `ExperimentResult` with each variant's metrics (docs/architecture.md §8 keys).

    Raises:
        ValueError: no variants, duplicate names, or a variant whose label source is missing.
    """
    _check_variants(variants, estimator, stereo_ranges, sample_frame_indices)
    uses = {v.source for v in variants}
    bins = bins or (estimator.bins if estimator is not None else RangeBins())
    map_config = map_config or experiment_map_config()
    results = [_variant_pipeline(v, sim_config, map_config, bins) for v in variants]
    camera = sim_config.camera.camera()
    renderer = TerrainRenderer(scenario.terrain, sim_config.max_range_m)
    coverage = CoverageAccumulator(renderer, sim_config.coverage_range_m)
    timings = {"render_s": 0.0, "inference_s": 0.0, "stereo_s": 0.0}
    samples: list[tuple[SimFrame, NDArray[np.float32]]] = []
    wanted_samples = set(sample_frame_indices)
    first: SimFrame | None = None
    frames = simulate_scenario(
        scenario, sim_config, bins=bins, stereo="stereo" in uses, coverage=coverage, renderer=renderer
    )
    count = 0
    t0 = time.perf_counter()
    for frame in tqdm(frames, total=len(scenario.path), desc=scenario.name, unit="frame", disable=not progress):
        timings["render_s"] += time.perf_counter() - t0
        first = first or frame
        want_model = "model" in uses or frame.index in wanted_samples
        cast_image = blue_green_cast(frame.image) if CAST_SOURCE in uses else None
        sources = _label_sources(frame, uses, want_model, estimator, stereo_ranges, bins, timings, cast_image, camera)
        if frame.index in wanted_samples:
            samples.append((frame, sources["model"]))
        for result in results:
            _map_frame(result, frame, sources, cast_image)
        count += 1
        t0 = time.perf_counter()
    if first is None:
        raise ValueError(f"scenario {scenario.name}: no frames")
    _score_variants(results, scenario, coverage, first, count)
    return ExperimentResult(scenario, results, count, samples, {k: round(v, 3) for k, v in timings.items()})


def _check_variants(variants, estimator, stereo_ranges, sample_frame_indices) -> None:
    if not variants:
        raise ValueError("run_experiment: no variants")
    names = [v.name for v in variants]
    if len(set(names)) != len(names):
        raise ValueError(f"run_experiment: duplicate variant names in {names}")
    uses = {v.labels for v in variants}
    if ("model" in uses or sample_frame_indices) and estimator is None:
        raise ValueError("run_experiment: model variants and sample frames need an estimator")
    if "stereo" in uses and stereo_ranges is None:
        raise ValueError("run_experiment: stereo variants need stereo_ranges")


def _variant_pipeline(v: Variant, sim_config: SimConfig, map_config: MapConfig, bins: RangeBins) -> VariantResult:
    map_config = replace(map_config, visibility_cleanup=v.visibility_cleanup)
    camera, mount = sim_config.camera.camera(), sim_config.camera.base_from_sensor()
    return VariantResult(v, Pipeline(None, camera, mount, map_config, v.sensor, bins=bins, motion_config=v.motion))


def _label_sources(
    frame, uses, want_model, estimator, stereo_ranges, bins, timings, cast_image, camera
) -> dict[str, NDArray]:
    """The class probabilities (C, H, W) of the frame from each label source the variants use (the network's
    through `camera`, which its familiarity's lens term reads)."""
    sources: dict[str, NDArray[np.float32]] = {}
    if want_model:
        t = time.perf_counter()
        sources["model"] = probabilities_of(estimator, frame.image, camera)[0]
        timings["inference_s"] += time.perf_counter() - t
    if cast_image is not None:
        t = time.perf_counter()
        sources[CAST_SOURCE] = probabilities_of(estimator, cast_image, camera)[0]
        timings["inference_s"] += time.perf_counter() - t
    if "oracle" in uses:
        sources["oracle"] = one_hot(frame.labels, bins.num_classes)
    if "stereo" in uses:
        t = time.perf_counter()
        stereo_range_m = stereo_ranges(frame.image, frame.right_image)
        probs = one_hot(labels_from_range(stereo_range_m, bins), bins.num_classes)
        # Unmatched pixels (NaN range) give no measurement rather than "free space".
        probs[:, np.isnan(stereo_range_m)] = np.nan
        sources["stereo"] = probs
        timings["stereo_s"] += time.perf_counter() - t
    return sources


def _map_frame(result: VariantResult, frame: SimFrame, sources: dict[str, NDArray], cast_image) -> None:
    v = result.variant
    pose = frame.estimate if v.pose == "estimated" else _certain(frame)
    image = cast_image if v.color_cast else frame.image
    t = time.perf_counter()
    outcome = result.pipeline.process_probabilities(sources[v.source], frame.stamp_ns, pose, image=image)
    result.wall_s += time.perf_counter() - t
    if not outcome.accepted:
        logger.warning("%s frame %d skipped: %s", v.name, frame.index, outcome.reason)


def _score_variants(results: list[VariantResult], scenario: Scenario, coverage, first: SimFrame, count: int) -> None:
    terrain = scenario.terrain
    true_terrain = TrueTerrain(terrain.heights_m, terrain.resolution_m, terrain.origin_m, coverage.mask)
    # The flown part of the transect in the map frame: the true path is the world's, and the map frame equals
    # it up to the first frame's anchor, which is well below a cell for the simulator's estimates.
    path_x = [pose.map_from_base.translation_m[0] for pose in scenario.path]
    path_x_range = (min(path_x), max(path_x))
    for result in results:
        t = time.perf_counter()
        result.fused = result.pipeline.fused()
        result.wall_s += time.perf_counter() - t
        estimate_0 = first.estimate.transform if result.variant.pose == "estimated" else first.map_from_base
        scores, result.truth = score_against_truth(
            result.fused, true_terrain, first.map_from_base, estimate_0, path_x_range
        )
        result.metrics = {
            **scores,
            "frames": count,
            "frames_skipped": result.pipeline.frames_skipped,
            "frames_motion_measured": result.pipeline.frames_motion_measured,
            "pose_refinements": result.pipeline.pose_refinements,
            "map_lengths": result.pipeline.map_lengths,
            "fit_matches": result.pipeline.fit_matches,
            "step_restarts": result.pipeline.step_restarts,
            "wall_s": round(result.wall_s, 3),
            "labels": result.variant.labels,
            "pose": result.variant.pose,
            "pixels": result.variant.sensor.pixels,
            "range_source": result.variant.sensor.range_source,
            "color_cast": result.variant.color_cast,
        }


def _certain(frame: SimFrame) -> PoseWithCovariance:
    return PoseWithCovariance(frame.map_from_base, np.eye(6) * TRUE_POSE_VARIANCE)
