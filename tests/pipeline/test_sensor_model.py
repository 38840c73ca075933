from dataclasses import replace

import numpy as np
import pytest

from reefmap.eval.experiment import one_hot
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.pipeline.measurement import height_measurements
from reefmap.pipeline.sensor_model import SensorModel, SensorModelConfig
from reefmap.ranging.bins import RangeBins, labels_from_range
from reefmap.ranging.edges import top_edge_mask
from reefmap.sim.config import CameraConfig

FREE = 3


def _flat_floor(height_m=1.0, pitch_down_deg=20.0, width=160, height=120):
    """Camera over the plane z = 0: true range image and the pose."""
    cam_cfg = CameraConfig(width_px=width, height_px=height, pitch_down_deg=pitch_down_deg)
    camera = cam_cfg.camera()
    mount = cam_cfg.base_from_sensor()
    map_from_base = Transform.from_ypr(0.3, 0.0, 0.0, [1.0, -2.0, height_m])
    rays_map = camera.pixel_rays @ (map_from_base @ mount).rotation.T
    origin_z = (map_from_base @ mount).translation_m[2]
    with np.errstate(divide="ignore"):
        range_m = np.where(rays_map[..., 2] < 0, origin_z / -rays_map[..., 2], np.inf)
    pose = PoseWithCovariance(map_from_base, np.diag([1e-4, 1e-4, 1e-4, 1e-5, 2e-5, 1e-3]))
    return camera, mount, pose, range_m


def test_oracle_top_edges_on_a_flat_floor_lie_on_the_floor():
    camera, mount, pose, range_m = _flat_floor()
    probs = one_hot(labels_from_range(range_m), 4)
    for source in ("far_edge", "mean"):  # one-hot probabilities: mu is the class's far edge
        model = SensorModel(camera, mount, config=SensorModelConfig(range_source=source))
        m = model.measure(probs, pose)
        assert len(m) > 3 * camera.width_px * 0.8  # three edges (2, 3, 4 m) in most columns
        if source == "mean":
            # along the edge pixel's own ray: up to one pixel's range step (0.14 m at 4 m here) beyond the edge,
            # so below the floor, by a few cm
            assert np.all(m.points_map[:, 2] <= 1e-9) and np.all(m.points_map[:, 2] > -0.05)
        else:
            # through the boundary with the pixel above: within half a pixel's range step of the floor
            assert np.all(np.abs(m.points_map[:, 2]) < 0.025)
        np.testing.assert_allclose(np.sort(np.unique(m.range_m)), [2.0, 3.0, 4.0])
        assert np.all(m.range_var_m2 == 0)
        # the height variance is the sensor model's (rotation covariance only here)
        _, expected = height_measurements(m.points_sensor, m.range_var_m2, pose, mount)
        np.testing.assert_allclose(m.height_var_m2, expected)


def test_split_probabilities_at_an_edge_bias_the_mean_mode_half_a_bin():
    camera, mount, pose, range_m = _flat_floor()
    labels = labels_from_range(range_m)
    probs = one_hot(labels, 4)
    # soften the near -> mid boundary: the last near pixel of each column is 50/50 near/mid
    edge = top_edge_mask(labels, FREE) & (labels == 0)
    probs[0][edge] = 0.5
    probs[1][edge] = 0.5
    mean = SensorModel(camera, mount, config=SensorModelConfig(range_source="mean")).measure(probs, pose)
    far = SensorModel(camera, mount, config=SensorModelConfig(range_source="far_edge")).measure(probs, pose)
    at_edge = np.isclose(mean.range_var_m2, 0.25)
    assert at_edge.sum() > 0.8 * camera.width_px
    np.testing.assert_allclose(mean.range_m[at_edge], 2.5)  # between the class ranges 2 and 3 m
    assert np.all(mean.points_map[at_edge, 2] < -0.1)  # half a bin beyond the floor along the ray
    near_far = far.range_m == 2.0
    assert np.all(np.abs(far.points_map[near_far, 2]) < 0.05)
    assert np.all(far.range_var_m2[np.isclose(far.range_var_m2, 0.25)] == 0.25)  # doubt kept as variance


def test_no_measurement_from_free_space_short_ranges_or_non_finite_pixels():
    camera, mount, pose, _ = _flat_floor()
    bins = RangeBins()
    probs = np.zeros((4, camera.height_px, camera.width_px), np.float32)
    probs[3] = 1.0
    model = SensorModel(camera, mount, bins, SensorModelConfig(pixels="all", all_pixels_stride_px=1))
    assert len(model.measure(probs, pose)) == 0  # all free
    # near everywhere but with its probability mass giving mu below tau_m: impossible with class ranges >= 2,
    # so use a bin layout whose near range is below tau_m
    short = RangeBins(edges_m=(2.0, 3.0, 4.0), class_ranges_m=(0.3, 3.0, 4.0, 5.0), min_range_m=0.45)
    probs_near = np.zeros_like(probs)
    probs_near[0] = 1.0
    model_short = SensorModel(camera, mount, short, SensorModelConfig(pixels="all", all_pixels_stride_px=1))
    assert len(model_short.measure(probs_near, pose)) == 0
    # NaN pixels give nothing, the others still measure
    probs_near[:, :10] = np.nan
    m = model.measure(probs_near, pose)
    assert len(m) == (camera.height_px - 10) * camera.width_px
    assert np.all(m.pixels_uv[:, 1] >= 10)


def test_all_pixels_mode_and_column_stride():
    camera, mount, pose, range_m = _flat_floor()
    probs = one_hot(labels_from_range(range_m), 4)
    every = SensorModel(camera, mount, config=SensorModelConfig(pixels="all", all_pixels_stride_px=2))
    m = every.measure(probs, pose)
    non_free = int(np.count_nonzero(labels_from_range(range_m)[::2, ::2] < 3))
    assert len(m) == non_free
    strided = SensorModel(camera, mount, config=SensorModelConfig(column_stride_px=4)).measure(probs, pose)
    assert np.all(strided.pixels_uv[:, 0] % 4 == 0) and len(strided) > 0


def test_bad_inputs_are_named():
    camera = PinholeCamera.from_fov(32, 24, 80.0)
    model = SensorModel(camera, Transform(np.eye(3), np.zeros(3)))
    pose = PoseWithCovariance(Transform(np.eye(3), np.zeros(3)), np.eye(6) * 1e-4)
    with pytest.raises(ValueError, match="probabilities: expected shape"):
        model.measure(np.zeros((4, 10, 10)), pose)
    with pytest.raises(ValueError, match="map_from_base"):
        model.measure(np.zeros((4, 24, 32)), Transform(np.eye(3), np.zeros(3)))
    with pytest.raises(ValueError, match="pixels"):
        SensorModelConfig(pixels="some")
    with pytest.raises(ValueError, match="range_source"):
        SensorModelConfig(range_source="median")


def test_probability_smoothing_removes_speckle_edges_and_keeps_true_ones():
    camera, mount, pose, range_m = _flat_floor()
    labels = labels_from_range(range_m)
    probs = one_hot(labels, 4)
    rng = np.random.default_rng(3)
    speckle = rng.random(labels.shape) < 0.02  # isolated wrong pixels: each one adds false edges
    noisy = probs.copy()
    noisy[:, speckle] = one_hot(np.zeros((1, int(speckle.sum())), np.uint8), 4)[:, 0]
    every_edge = SensorModelConfig(skip_occlusion_edges=False)
    plain = SensorModel(camera, mount, config=every_edge).measure(noisy, pose)
    smoothed = SensorModel(camera, mount, config=replace(every_edge, smoothing_px=5)).measure(noisy, pose)
    clean = SensorModel(camera, mount, config=every_edge).measure(probs, pose)
    assert len(plain) > 1.3 * len(clean)
    assert abs(len(smoothed) - len(clean)) < 0.1 * len(clean)
    assert np.all(np.abs(smoothed.points_map[:, 2]) < 0.05)
    # unknown pixels stay unknown and do not leak into their neighbours' averages
    holes = probs.copy()
    holes[:, :, :20] = np.nan
    m = SensorModel(camera, mount, config=SensorModelConfig(smoothing_px=5)).measure(holes, pose)
    assert len(m) > 0 and np.all(m.pixels_uv[:, 0] >= 20)
    with pytest.raises(ValueError, match="smoothing_px"):
        SensorModelConfig(smoothing_px=0)


def test_fast_labels_match_argmax_and_mark_non_finite_pixels(rng):
    from reefmap.pipeline.sensor_model import labels_of

    probs = rng.random((4, 30, 40)).astype(np.float32)
    probs[:, 0, 0] = 0.25  # ties: the first maximum wins, as np.argmax
    np.testing.assert_array_equal(labels_of(probs), np.argmax(probs, axis=0))
    probs[2, 5, 5] = np.nan
    probs[0, 6, 6] = np.inf
    labels = labels_of(probs.astype(np.float64))
    assert labels[5, 5] == -1 and labels[6, 6] == -1 and labels.dtype == np.int8
    with pytest.raises(ValueError, match="probabilities"):
        labels_of(probs[0])
