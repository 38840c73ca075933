"""The posterior sensor: a textured floor flown over converges to its ranges; a blank one keeps the prior; a
confident wrong prior yields to the motion; a refused frame leaves no trace."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.geometry.steps import StepFilterConfig
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.motion_sensor import MotionSensorConfig
from reefmap.pipeline.pipeline import Pipeline
from reefmap.pipeline.posterior_sensor import PosteriorSensor, PosteriorSensorConfig, block_probabilities
from reefmap.ranging.bins import RangeBins
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig
from reefmap.ranging.motion.posterior import class_log_prior, posterior_moments
from tests.textured_floor import CAMERA, map_from_sensor, render

BINS = RangeBins()
MOUNT = Transform(np.eye(3), np.zeros(3))
STEP_M = 0.08
SWEEP = MotionStereoConfig(lags_frames=(2, 4), downsample=2, max_range_m=6.0, hypotheses=48, window_px=5)
EVEN = np.full((BINS.num_classes, CAMERA.height_px, CAMERA.width_px), 0.25, dtype=np.float32)


def _vague(range_m: np.ndarray) -> np.ndarray:
    """A network that knows open water when it sees it and nothing about the floor's range."""
    probabilities = EVEN.copy()
    water = ~np.isfinite(range_m)
    probabilities[:, water] = 0.01
    probabilities[BINS.free_class, water] = 0.97
    return probabilities


def _pose(index: int) -> PoseWithCovariance:
    return PoseWithCovariance(map_from_sensor(STEP_M * index), np.diag([1e-6] * 3 + [1e-8] * 3))


def _sensor(**kwargs) -> PosteriorSensor:
    return PosteriorSensor(CAMERA, MOUNT, BINS, SWEEP, PosteriorSensorConfig(**kwargs), max_range_m=3.0)


def _fly(sensor: PosteriorSensor, frames: int, probabilities=_vague, blank: bool = False):
    measurements = None
    for k in range(frames):
        image, range_m = render(map_from_sensor(STEP_M * k))
        if blank:
            image = np.full_like(image, 128)
        probs = probabilities(range_m) if callable(probabilities) else probabilities
        measurements = sensor.measure(image, probs, _pose(k))
        sensor.push(image, _pose(k))
    return measurements, range_m


def _true_range_at(measurements, range_m):
    u, v = measurements.pixels_uv.T
    # the block centre (u + 0.5, v + 0.5) of a 2 x 2 block: the mean of its four pixels' ranges
    return (
        range_m[v : v + 2, u : u + 2].mean()
        if np.ndim(u) == 0
        else np.array([range_m[b : b + 2, a : a + 2].mean() for a, b in zip(u, v, strict=True)])
    )


def test_a_textured_floor_converges_to_its_ranges_inside_two_sigma():
    everything, range_m = _fly(_sensor(), 10)
    truth = _true_range_at(everything, range_m)
    # the open water says "free": nothing measures there but the few blocks whose NCC window reaches down onto
    # the floor, and those widely
    water = ~np.isfinite(truth)
    assert water.sum() < 0.02 * len(everything)
    assert np.all(np.sqrt(everything.range_var_m2[water]) > 1.0)
    measurements, truth = everything.subset(~water), truth[~water]
    assert len(measurements) > 300
    error = measurements.range_m - truth
    sigma = np.sqrt(measurements.range_var_m2)
    assert np.mean(np.abs(error) <= 2 * sigma) >= 0.95
    assert np.median(np.abs(error) / truth) < 0.03
    # the motion decided nearly everywhere: most measurements are narrow (their variance inflated by the frames
    # of evidence behind them, which the map will fuse again)
    assert np.median(sigma / truth) < 0.1


def test_a_blank_floor_keeps_the_prior():
    sensor = _sensor()
    probabilities = np.zeros_like(EVEN)
    probabilities[0] = 0.9  # "near"
    probabilities[1:] = 0.1 / 3
    _fly(sensor, 6, probabilities, blank=True)
    band_low = np.array([BINS.min_range_m, *BINS.edges_m])
    band_high = np.array([*BINS.edges_m, np.inf])
    prior = class_log_prior(
        block_probabilities(probabilities, 2)[:, ::2, ::2],
        band_low,
        band_high,
        SWEEP.hypotheses_m,
        PosteriorSensorConfig().likelihood,
    )
    alone = posterior_moments(prior, np.zeros_like(prior), SWEEP.hypotheses_m)
    # the evidence is flat to rounding, which only picks another of the flat band's equal peaks: the
    # moments lump the peak's five states at its centre, so the mean moves by a fraction of a step
    np.testing.assert_allclose(sensor.last_posterior.range_m, alone.range_m, rtol=5e-3)
    np.testing.assert_allclose(sensor.last_posterior.beyond, alone.beyond, rtol=1e-9)


def test_a_confident_wrong_prior_is_overruled_by_consistent_motion():
    wrong = np.zeros_like(EVEN)
    wrong[2] = 0.97  # "far, 3-4 m" over a floor at 1-3 m
    wrong[[0, 1, 3]] = 0.01
    measurements, range_m = _fly(_sensor(), 10, wrong)
    truth = _true_range_at(measurements, range_m)
    near = truth < 2.5
    assert near.sum() > 200
    relative = np.abs(measurements.range_m[near] - truth[near]) / truth[near]
    assert np.median(relative) < 0.03


def test_the_first_frame_measures_with_its_prior_alone():
    sensor = _sensor()
    image, _ = render(map_from_sensor(0.0))
    probabilities = np.zeros_like(EVEN)
    probabilities[1] = 1.0  # "mid, 2-3 m" everywhere
    measurements = sensor.measure(image, probabilities, _pose(0))
    assert len(measurements) > 0
    # a wide measurement in the band, pulled nearer by the prior's floor (spread evenly over the hypotheses,
    # which are denser near)
    assert np.all((measurements.range_m > 2.0) & (measurements.range_m < 2.6))
    assert np.all(np.sqrt(measurements.range_var_m2) > 0.25)
    # a class as wide as its range ("near", 0.45-2 m) is a stretch of the ray, not a point: no measurement
    probabilities[0], probabilities[1] = 1.0, 0.0
    assert len(_sensor().measure(image, probabilities, _pose(0))) == 0


def test_a_refused_frame_is_not_kept():
    sensor = _sensor()
    image, _ = render(map_from_sensor(0.0))
    sensor.measure(image, EVEN, _pose(0))
    other, _ = render(map_from_sensor(0.08))
    with pytest.raises(ValueError, match="last given to measure"):
        sensor.push(other, _pose(1))


def test_the_refinements_counts_move_only_with_the_frames_kept():
    sensor = _sensor()
    _fly(sensor, 8)
    refined, matches = dict(sensor.refinements), dict(sensor.fit_matches)
    assert refined["refined"] > 0 and matches["kept"] >= 30 * refined["refined"] and matches["rejected"] >= 0
    # a frame measured and then refused by the map (never pushed) leaves every count as it was
    image, range_m = render(map_from_sensor(STEP_M * 8))
    sensor.measure(image, _vague(range_m), _pose(8))
    assert sensor.refinements == refined and sensor.fit_matches == matches


def test_the_pipeline_maps_a_floor_densely_in_posterior_mode():
    motion = MotionSensorConfig(mode="posterior", sweep=SWEEP, max_range_m=3.0, confirm_scans=1, confirm_radius_cells=0)
    pipeline = Pipeline(
        None, CAMERA, MOUNT, MapConfig(resolution_m=0.05, length_m=(8.0, 6.0)), bins=BINS, motion_config=motion
    )
    for k in range(10):
        image, range_m = render(map_from_sensor(STEP_M * k))
        result = pipeline.process_probabilities(_vague(range_m), (k + 1) * 200_000_000, _pose(k), image=image)
        # the vague prior alone measures nothing, nor do one or two sources (a peak must hold 0.8 of the
        # posterior); from the fourth frame on, the motion does
        assert result.accepted and (result.measurements > 100) == (k >= 3)
    fused = pipeline.fused()
    elevation = fused["elevation"]
    observed = np.isfinite(elevation)
    assert observed.sum() > 1000
    assert np.mean(np.abs(elevation[observed]) <= 0.05) > 0.8
    # the floor z = 0 within the bounds
    assert np.mean((fused["lower_bound"][observed] <= 0) & (fused["upper_bound"][observed] >= 0)) >= 0.95


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"decay": 1.0}, "decay"), ({"stride_blocks": 0}, "stride_blocks"), ({"min_peak_mass": 2.0}, "min_peak_mass")],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PosteriorSensorConfig(**kwargs)


@pytest.mark.parametrize(("downsample", "stride"), [(1, 1), (2, 1), (2, 2), (2, 3), (4, 2)])
def test_block_probabilities_are_the_block_means_at_every_stride_th_block(downsample, stride):
    probs = np.random.default_rng(3).random((3, 24, 36)).astype(np.float32)
    probs[1, 5, 7] = np.nan
    s = downsample
    means = probs.reshape(3, 24 // s, s, 36 // s, s).mean(axis=(2, 4), dtype=np.float64)[:, ::stride, ::stride]
    np.testing.assert_allclose(block_probabilities(probs, s, stride), means, rtol=1e-12, equal_nan=True)
    with pytest.raises(ValueError, match="stride: must be a whole number >= 1"):
        block_probabilities(probs, s, 0)


def test_the_last_frame_records_the_relative_poses_it_swept_against():
    from reefmap.ranging.motion.pose_refine import PoseRefineConfig

    for enabled in (False, True):
        sensor = _sensor(refine=PoseRefineConfig(enabled=enabled))
        _fly(sensor, 9)
        assert set(sensor.last_source_moves) == set(SWEEP.lags_frames)
        for lag, move in sensor.last_source_moves.items():
            navigation = _pose(8 - lag).transform.inverse() @ _pose(8).transform
            # the refinement's accuracy is tests/ranging/motion/test_pose_refine.py's; here: it is what was used
            assert np.allclose(move.matrix, navigation.matrix) != (enabled and sensor.refinements["refined"] > 0)
        assert (sensor.last_refine_s > 0) == enabled


def test_the_relative_poses_uncertainty_widens_every_measurement():
    from reefmap.ranging.motion.pose_refine import PoseRefineConfig

    # the navigation's step length known to 10 % (the images do not observe it): every range inherits that share
    loose, _ = _fly(_sensor(refine=PoseRefineConfig(enabled=False, scale_sd=0.1)), 8)
    tight, _ = _fly(_sensor(refine=PoseRefineConfig(enabled=False, scale_sd=0.01)), 8)
    assert len(loose) > 300
    assert np.all(np.sqrt(loose.range_var_m2) >= 0.1 * loose.range_m * (1 - 1e-9))
    # the same evidence: where both measure, the looser pose only adds variance
    common = {tuple(uv): var for uv, var in zip(tight.pixels_uv.tolist(), tight.range_var_m2, strict=True)}
    pairs = np.array(
        [
            (var, common[tuple(uv)])
            for uv, var in zip(loose.pixels_uv.tolist(), loose.range_var_m2, strict=True)
            if tuple(uv) in common
        ]
    )
    assert len(pairs) > 300 and np.all(pairs[:, 0] > pairs[:, 1])


_STEPS_OFF = StepFilterConfig(enabled=False)


def _fly_pipeline(map_length, errors_m, growth_m2=0.004**2, steps=_STEPS_OFF):
    """A posterior-mode pipeline over the floor with the navigation's positions off along the track by
    `errors_m`, its position variance growing by `growth_m2` a frame (odometry's), its steps filtered by `steps`
    (default: not, the navigation's own); (the pipeline, per frame: {lag: (swept length, navigation's length,
    true length)})."""
    from reefmap.ranging.motion.pose_refine import PoseRefineConfig

    posterior = PosteriorSensorConfig(refine=PoseRefineConfig(map_length=map_length, min_matches=20))
    motion = MotionSensorConfig(
        mode="posterior",
        sweep=SWEEP,
        posterior=posterior,
        steps=steps,
        max_range_m=3.0,
        confirm_scans=1,
        confirm_radius_cells=0,
    )
    pipeline = Pipeline(
        None, CAMERA, MOUNT, MapConfig(resolution_m=0.05, length_m=(8.0, 6.0)), bins=BINS, motion_config=motion
    )
    lengths = []
    for k, error in enumerate(errors_m):
        image, range_m = render(map_from_sensor(STEP_M * k))
        pose = PoseWithCovariance(map_from_sensor(STEP_M * k + error), np.diag([1e-6 + growth_m2 * k] * 3 + [1e-8] * 3))
        assert pipeline.process_probabilities(_vague(range_m), (k + 1) * 200_000_000, pose, image=image).accepted
        lengths.append(
            {
                lag: (np.linalg.norm(move.translation_m), STEP_M * lag + error - errors_m[k - lag], STEP_M * lag)
                for lag, move in pipeline.motion.last_source_moves.items()
            }
        )
    return pipeline, lengths


def test_the_live_maps_heights_correct_the_navigations_step_lengths():
    from reefmap.ranging.motion.map_length import MapLengthConfig

    # the navigation's frame-to-frame error along the track: 4 mm on 8 cm steps, as the simulator's drift
    errors = np.random.default_rng(5).normal(0.0, 0.004, 16)
    # the test's map has 5 cm cells (the shipped 2 cm): its neighbours' steps, which count in a height's variance,
    # are larger, so the usable cells' limit is raised with them
    pipeline, lengths = _fly_pipeline(MapLengthConfig(max_height_sd_m=0.1), errors)
    assert pipeline.map_lengths["fused"] >= 10
    late = [values for frame in lengths[8:] for values in frame.values()]
    swept, navigation, truth = np.array(late).T
    assert np.mean(np.abs(swept - truth)) < 0.75 * np.mean(np.abs(navigation - truth))
    # off, or a navigation that claims no error (its covariance does not grow): the refined lengths are the
    # navigation's (two frames do not observe them)
    for config, growth, counted in ((MapLengthConfig(enabled=False), 0.004**2, 0), (MapLengthConfig(), 0.0, 20)):
        pipeline, lengths = _fly_pipeline(config, errors, growth)
        assert sum(pipeline.map_lengths.values()) == pipeline.map_lengths["navigation_certain"] >= counted
        swept, navigation, _ = np.array([values for frame in lengths[8:] for values in frame.values()]).T
        np.testing.assert_allclose(swept, navigation, rtol=0.01)


def test_the_map_heights_given_to_the_length_fit_count_a_steep_face_as_uncertain():
    motion = MotionSensorConfig(mode="posterior", sweep=SWEEP, max_range_m=3.0)
    pipeline = Pipeline(None, CAMERA, MOUNT, MapConfig(resolution_m=0.1, length_m=(2.0, 2.0)), motion_config=motion)
    grid = pipeline.mapper.map.grid
    x, _ = grid.cell_positions()
    grid["elevation"][:] = np.where(x > 0.0, 0.5, 0.0)  # a 0.5 m step across the window
    grid["variance"][:] = 1e-4
    assert pipeline.motion.map_heights is not None
    h, var = pipeline.motion.map_heights(np.array([[0.45, 0.0], [0.05, 0.0], [-0.05, 0.0], [-0.45, 0.0], [5.0, 0.0]]))
    np.testing.assert_allclose(h[:4], [0.5, 0.5, 0.0, 0.0])
    # the two cells beside the step: their own variance and the step's square
    np.testing.assert_allclose(var[:4], [1e-4, 1e-4 + 0.25, 1e-4 + 0.25, 1e-4])
    assert np.isnan(h[4]) and np.isnan(var[4])  # off the window
