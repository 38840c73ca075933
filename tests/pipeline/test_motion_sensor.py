"""The motion sensor in the pipeline: a textured floor flown over is mapped flat from the sweep's ranges."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from reefmap.eval.experiment import default_variants
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.io.config import ConfigError, load_config
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.config import PipelineConfig
from reefmap.pipeline.motion_sensor import (
    MotionSensor,
    MotionSensorConfig,
    gated_motion_config,
    map_config_with_motion,
    neighbours_agree,
)
from reefmap.pipeline.pipeline import Pipeline
from reefmap.ranging.bins import RangeBins, labels_from_range
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig
from tests.textured_floor import CAMERA, map_from_sensor, render

BINS = RangeBins()
MOUNT = Transform(np.eye(3), np.zeros(3))  # base = camera, so the pose is the camera's
STEP_M = 0.08  # 0.4 m/s at 5 Hz
SMALL_MAP = MapConfig(resolution_m=0.05, length_m=(8.0, 6.0))


def _frame(index: int):
    camera_pose = map_from_sensor(STEP_M * index)
    image, range_m = render(camera_pose)
    probabilities = np.eye(BINS.num_classes, dtype=np.float32)[labels_from_range(range_m, BINS)].transpose(2, 0, 1)
    pose = PoseWithCovariance(camera_pose, np.diag([1e-6] * 3 + [1e-8] * 3))
    return image, probabilities, pose


def _config(**kwargs) -> MotionSensorConfig:
    sweep = MotionStereoConfig(lags_frames=(2, 4), downsample=1, max_range_m=4.0, hypotheses=40, window_px=5)
    return replace(gated_motion_config(), sweep=sweep, **kwargs)


def _fly(pipeline: Pipeline, frames: int):
    results = []
    for k in range(frames):
        image, probabilities, pose = _frame(k)
        results.append(pipeline.process_probabilities(probabilities, (k + 1) * 200_000_000, pose, image=image))
    return results


def test_a_flat_floor_is_mapped_flat_from_the_motion():
    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    results = _fly(pipeline, 8)
    # no measurements until the stream holds the longest lag (4 frames), the sweep's after
    assert [r.measurements for r in results[:4]] == [0, 0, 0, 0]
    assert all(r.accepted for r in results) and all(r.measurements > 200 for r in results[4:])
    assert pipeline.frames_motion_measured == 4
    ranges = pipeline.last_measurements.range_m
    assert ranges.max() <= 2.5 and ranges.min() >= BINS.min_range_m
    heights = pipeline.last_measurements.points_map[:, 2]
    assert np.median(np.abs(heights)) < 0.01 and np.percentile(np.abs(heights), 95) < 0.04
    elevation = pipeline.fused()["elevation"]
    observed = np.isfinite(elevation)
    assert observed.sum() > 100 and np.median(np.abs(elevation[observed])) < 0.01


def test_the_classes_measure_until_the_stream_is_ready_when_asked():
    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config(classes_until_ready=True))
    results = _fly(pipeline, 5)
    assert all(r.measurements > 0 for r in results)
    assert pipeline.frames_motion_measured == 1


def test_the_classes_veto_ranges_outside_their_band():
    """Probabilities that call every pixel open water leave no sweep range in."""
    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    for k in range(6):
        image, probabilities, pose = _frame(k)
        free = np.zeros_like(probabilities)
        free[BINS.free_class] = 1.0
        result = pipeline.process_probabilities(free, (k + 1) * 200_000_000, pose, image=image)
        assert result.accepted and result.measurements == 0
    assert pipeline.frames_motion_measured == 2


def test_a_frame_without_its_image_is_skipped_and_kept_out_of_the_stream():
    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    _fly(pipeline, 4)
    before = pipeline.fused()["elevation"].copy()
    _, probabilities, pose = _frame(4)
    result = pipeline.process_probabilities(probabilities, 5 * 200_000_000, pose)
    assert not result.accepted and "the motion sensor needs the frame" in result.reason
    image, _, _ = _frame(4)
    result = pipeline.process_probabilities(probabilities, 5 * 200_000_000, pose, image=image[:, :, :2])
    assert not result.accepted and "(96, 128, 3) uint8" in result.reason
    # a bad pose is skipped before it can become a source frame
    result = pipeline.process_probabilities(probabilities, 5 * 200_000_000, pose.transform, image=image)
    assert not result.accepted and "PoseWithCovariance" in result.reason
    assert pipeline.frames_skipped == 3 and len(pipeline.motion._history) == 4
    np.testing.assert_array_equal(pipeline.fused()["elevation"], before)


def test_the_sensor_refuses_to_sweep_before_it_is_ready():
    sensor = MotionSensor(CAMERA, MOUNT, BINS, _config())
    image, probabilities, pose = _frame(0)
    assert not sensor.ready
    with pytest.raises(RuntimeError, match="does not hold the longest lag"):
        sensor.measure(image, probabilities, pose)
    for k in range(4):
        sensor.push(*_frame(k)[::2])
    assert sensor.ready
    with pytest.raises(ValueError, match=r"probabilities: expected shape \(4, 96, 128\)"):
        sensor.measure(image, probabilities[:3], pose)


def test_neighbours_agree_by_hand():
    r = np.full((5, 5), 2.0)
    r[2, 2] = 2.5  # an outlier among equal neighbours
    r[0, 4] = np.nan
    keep = neighbours_agree(r, 0.05, 4)
    assert not keep[2, 2] and keep[1, 1] and not keep[0, 4]
    lone = np.full((3, 3), np.nan)
    lone[1, 1] = 1.0
    assert not neighbours_agree(lone, 0.05, 1)[1, 1] and neighbours_agree(lone, 0.05, 0)[1, 1]
    pair = lone.copy()
    pair[1, 2] = 1.04
    assert neighbours_agree(pair, 0.05, 1)[1, 1] and not neighbours_agree(pair, 0.03, 1)[1, 1]
    with pytest.raises(ValueError, match=r"expected \(h, w\)"):
        neighbours_agree(np.ones(3), 0.05, 1)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"max_range_m": float("nan")}, "max_range_m"),
        ({"max_range_m": 0.3}, "must exceed sweep.min_range_m"),
        ({"range_sd_per_m2": 0.0}, "range_sd_per_m2 must be > 0"),
        ({"lag_agreement": -0.1}, "lag_agreement"),
        ({"min_neighbours": 9}, "min_neighbours"),
        ({"sweep": {"window_px": 5}}, "expected a MotionStereoConfig"),
        ({"confirm_scans": 0}, "confirm_scans: must be a whole number >= 1, got 0"),
        ({"confirm_radius_cells": -1}, "confirm_radius_cells: must be a whole number >= 0, got -1"),
        ({"confirm_scans": 2.0}, "confirm_scans: must be a whole number >= 1, got 2.0"),
        ({"confirm_radius_cells": True}, "confirm_radius_cells: must be a whole number >= 0, got True"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MotionSensorConfig(**kwargs)


def test_the_motion_section_loads_from_yaml(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text("motion:\n  enabled: true\n  max_range_m: 2.0\n  sweep:\n    lags_frames: [2, 5]\n")
    config = load_config(PipelineConfig, path)
    assert config.motion.enabled and config.motion.max_range_m == 2.0
    # the section's other keys keep the motion sensor's own sweep defaults (not MotionStereoConfig's)
    assert config.motion.sweep.lags_frames == (2, 5) and config.motion.sweep.max_range_m == 6.0
    path.write_text("motion:\n  mode: posterior\n  posterior: {decay: 0.7, likelihood: {outlier_share: 0.5}}\n")
    posterior = load_config(PipelineConfig, path).motion.posterior
    assert posterior.decay == 0.7 and posterior.likelihood.outlier_share == 0.5
    assert posterior.likelihood.score_temperature == MotionSensorConfig().posterior.likelihood.score_temperature
    # the step filter's section: a partial one keeps its other defaults
    path.write_text("motion:\n  steps:\n    velocity_walk_m_s: [0.001, 0.001, 0.1]\n")
    steps = load_config(PipelineConfig, path).motion.steps
    assert steps.velocity_walk_m_s == (0.001, 0.001, 0.1) and steps.enabled and steps.max_gap_s == 1.0
    # bad values and unknown keys, the steps' too, are named
    for text, named in (
        ("mode: best", "mode"),
        ("sweep:\n    lags: [2]", "lags"),
        ("steps:\n    velocity_walk_m_s: [0.001, -1, 0.1]", "velocity_walk_m_s"),
        ("steps:\n    gate: 3", "gate"),
    ):
        path.write_text(f"motion:\n  {text}\n")
        with pytest.raises(ConfigError, match=named):
            load_config(PipelineConfig, path)
    assert PipelineConfig().motion.enabled


def test_the_default_mode_measures_from_the_motion_and_the_class_modes_do_not():
    variants = {v.name: v for v in default_variants(stereo=False)}
    assert variants["default"].motion == MotionSensorConfig() and variants["default"].pose == "estimated"
    assert variants["default"].motion.mode == "posterior" and variants["gated"].motion == gated_motion_config()
    assert variants["color_cast"].motion == MotionSensorConfig() and variants["color_cast"].color_cast
    assert variants["default_true_pose"].motion.enabled and variants["default_true_pose"].pose == "true"
    for name in ("classes", "classes_smoothed", "paper", "oracle", "oracle_true_pose", "all_pixels"):
        assert not variants[name].motion.enabled, name
    # a Pipeline built without a motion config has none; the commands' config has it on
    assert Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS).motion is None
    assert MotionSensorConfig().enabled


def test_class_measurements_beyond_the_sweep_come_with_inflated_variances():
    plain = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    both = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config(classes_beyond_m=2.5))
    _fly(plain, 6)
    _fly(both, 6)
    sweep, mixed = plain.last_measurements, both.last_measurements
    extra = mixed.subset(np.arange(len(mixed)) >= len(sweep))
    np.testing.assert_array_equal(mixed.range_m[: len(sweep)], sweep.range_m)
    assert len(extra) > 50 and np.all(extra.range_m > 2.5)
    classes = both.sensor.measure(*_frame(5)[1:])
    far = classes.subset(classes.range_m > 2.5)
    np.testing.assert_allclose(extra.height_var_m2, 10.0 * far.height_var_m2)
    np.testing.assert_allclose(extra.range_var_m2, 10.0 * far.range_var_m2)
    with pytest.raises(ValueError, match="class_variance_gain"):
        MotionSensorConfig(class_variance_gain=0.5)
    with pytest.raises(ValueError, match="classes_beyond_m"):
        MotionSensorConfig(classes_beyond_m=float("nan"))


def test_bad_probabilities_are_refused_during_the_warm_up_too():
    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    image, probabilities, pose = _frame(0)
    result = pipeline.process_probabilities(probabilities[:3], 200_000_000, pose, image=image)
    assert not result.accepted and "probabilities: expected shape (4, 96, 128)" in result.reason
    assert len(pipeline.motion._history) == 0 and pipeline.frames_skipped == 1


def test_the_motion_sensor_raises_the_maps_confirmation_and_the_class_modes_keep_theirs():
    raised = map_config_with_motion(SMALL_MAP, _config(confirm_scans=3, confirm_radius_cells=1))
    assert (raised.min_support_scans, raised.support_radius_cells) == (3, 1)
    assert raised.resolution_m == SMALL_MAP.resolution_m and raised.length_m == SMALL_MAP.length_m
    # a map asking for more keeps its own; the sensor off, or none, leaves the map as given
    strict = MapConfig(min_support_scans=4, support_radius_cells=3)
    assert map_config_with_motion(strict, _config()) == strict
    assert map_config_with_motion(SMALL_MAP, MotionSensorConfig(enabled=False)) == SMALL_MAP
    assert map_config_with_motion(SMALL_MAP, None) == SMALL_MAP
    gated = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=gated_motion_config())
    assert (gated.map_config.min_support_scans, gated.map_config.support_radius_cells) == (2, 2)
    # the posterior's evidence is already several frames': the default asks the map for no confirmation
    default = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=MotionSensorConfig())
    assert default.map_config == SMALL_MAP
    classes = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS)
    assert classes.map_config == SMALL_MAP


def test_one_sweeps_cells_show_only_once_another_frame_confirms_them():
    confirmed = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    unconfirmed = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config(confirm_scans=1))
    _fly(confirmed, 5)  # the fifth frame is the first the sweep measures
    _fly(unconfirmed, 5)
    assert confirmed.frames_motion_measured == 1 and confirmed.last_measurements.range_m.size > 200
    assert not np.isfinite(confirmed.fused()["elevation"]).any()
    lone = np.isfinite(unconfirmed.fused()["elevation"])
    assert lone.sum() > 100
    image, probabilities, pose = _frame(5)
    confirmed.process_probabilities(probabilities, 6 * 200_000_000, pose, image=image)
    elevation = confirmed.fused()["elevation"]
    shown = np.isfinite(elevation)
    # the second sweep confirms most of what the first one saw, and the flat floor stays flat
    assert (shown & lone).sum() > 0.5 * lone.sum() and np.median(np.abs(elevation[shown])) < 0.01


def test_the_pipeline_counts_the_step_filters_restarts_of_accepted_frames_only():
    from reefmap.geometry.steps import StepFilterConfig

    pipeline = Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config())
    _fly(pipeline, 3)
    image, probabilities, pose = _frame(3)
    # a frame the map refuses (its stamp not after the last) leaves no trace in the filter
    assert not pipeline.process_probabilities(probabilities, 200_000_000, pose, image=image).accepted
    # two seconds without a frame: the velocity starts again
    assert pipeline.process_probabilities(probabilities, 2_800_000_000, pose, image=image).accepted
    assert pipeline.step_restarts == {"gap": 1, "jump": 0, "fix": 0}
    off = Pipeline(
        None, CAMERA, MOUNT, SMALL_MAP, bins=BINS, motion_config=_config(steps=StepFilterConfig(enabled=False))
    )
    _fly(off, 2)
    assert off.step_restarts == {} and Pipeline(None, CAMERA, MOUNT, SMALL_MAP, bins=BINS).step_restarts == {}
