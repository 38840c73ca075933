import numpy as np
import pytest

from reefmap.eval.experiment import one_hot
from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.pipeline import Pipeline
from reefmap.ranging.bins import labels_from_range
from reefmap.ranging.network.infer import RangeEstimator
from reefmap.sim.config import CameraConfig


def _floor_frames(count=12, width=128, height=96, step_m=0.1):
    """Oracle probabilities of a camera flying 1 m over the plane z = 0, with growing pose covariance."""
    cam_cfg = CameraConfig(width_px=width, height_px=height, pitch_down_deg=20.0)
    camera, mount = cam_cfg.camera(), cam_cfg.base_from_sensor()
    frames = []
    for k in range(count):
        map_from_base = Transform.from_ypr(0.0, 0.0, 0.0, [k * step_m, 0.0, 1.0])
        map_from_sensor = map_from_base @ mount
        rays = camera.pixel_rays @ map_from_sensor.rotation.T
        with np.errstate(divide="ignore"):
            range_m = np.where(rays[..., 2] < 0, map_from_sensor.translation_m[2] / -rays[..., 2], np.inf)
        cov = np.diag([1e-5, 1e-5, 1e-5, 1e-6, 1e-6, 1e-6]) * (1 + k)
        frames.append((one_hot(labels_from_range(range_m), 4), k * 200_000_000, PoseWithCovariance(map_from_base, cov)))
    return camera, mount, frames


def _layers(pipeline):
    grid = pipeline.mapper.map.grid
    return {name: grid[name].copy() for name in grid.layers}


def test_oracle_frames_map_a_flat_floor_with_bounds_around_it():
    camera, mount, frames = _floor_frames()
    pipeline = Pipeline(None, camera, mount, MapConfig(length_m=(8.0, 8.0)))
    for probs, stamp, pose in frames:
        result = pipeline.process_probabilities(probs, stamp, pose)
        assert result.accepted and result.measurements > 0
    fused = pipeline.fused()
    observed = np.isfinite(fused["elevation"])
    assert observed.sum() > 500
    assert np.nanmax(np.abs(fused["elevation"])) < 0.06
    inside = (fused["lower_bound"][observed] <= 0.0) & (fused["upper_bound"][observed] >= 0.0)
    assert inside.mean() > 0.95
    assert pipeline.frames_accepted == len(frames) and pipeline.frames_skipped == 0


def test_bad_frames_are_skipped_counted_and_leave_the_map_unchanged(caplog):
    camera, mount, frames = _floor_frames(count=3)
    pipeline = Pipeline(None, camera, mount, MapConfig(length_m=(6.0, 6.0)))
    pipeline.process_probabilities(*frames[0])
    before = _layers(pipeline)
    probs, stamp, pose = frames[1]
    bad = [
        (probs[:, :10], stamp, pose),  # wrong size
        (probs, frames[0][1], pose),  # stamp not after the previous
        (probs, stamp, pose.transform),  # no covariance
        (probs, float(stamp), pose),  # not integer nanoseconds
    ]
    for args in bad:
        result = pipeline.process_probabilities(*args)
        assert not result.accepted and result.reason
    assert pipeline.frames_skipped == len(bad)
    after = _layers(pipeline)
    for name in before:
        np.testing.assert_array_equal(before[name], after[name])
    assert "skipped" in caplog.text
    assert pipeline.process_probabilities(*frames[1]).accepted  # and the stream goes on


def test_images_through_the_shipped_model(tmp_path):
    estimator = RangeEstimator()
    cam_cfg = CameraConfig()
    pipeline = Pipeline(estimator, cam_cfg.camera(), cam_cfg.base_from_sensor(), MapConfig())
    pose = PoseWithCovariance(Transform(np.eye(3), np.array([0.0, 0.0, 1.0])), np.eye(6) * 1e-6)
    image = np.full((384, 512, 3), 40, np.uint8)
    result = pipeline.process(image, 1, pose)
    assert result.accepted and result.inference_s > 0
    small = pipeline.process(np.zeros((100, 100, 3), np.uint8), 2, pose)
    assert not small.accepted and "image" in small.reason
    floats = pipeline.process(image.astype(np.float32), 3, pose)
    assert not floats.accepted and "uint8" in floats.reason
    assert pipeline.frames_skipped == 2
    with pytest.raises(RuntimeError, match="estimator"):
        Pipeline(None, cam_cfg.camera(), cam_cfg.base_from_sensor()).process(image, 1, pose)


def _all_near(images):
    """(1, 4, H, W) probabilities of an (H, W, 3) image: every pixel near."""
    probs = np.zeros((1, 4, *np.asarray(images).shape[:2]), np.float32)
    probs[:, 0] = 1.0
    return probs


class _CallCounter:
    """An estimator of the plain protocol (`probabilities(images)`) that counts its calls (and labels every
    pixel near)."""

    bins = RangeEstimator().bins

    def __init__(self):
        self.calls = 0

    def probabilities(self, images):
        self.calls += 1
        return _all_near(images)


def test_a_pose_without_covariance_is_skipped_before_the_estimator_runs():
    estimator = _CallCounter()
    cam_cfg = CameraConfig(width_px=64, height_px=48)
    pipeline = Pipeline(estimator, cam_cfg.camera(), cam_cfg.base_from_sensor(), MapConfig())
    vehicle = Transform.from_ypr(0.3, 0.1, -0.2, [0.0, 0.0, 1.0])
    result = pipeline.process(np.zeros((48, 64, 3), np.uint8), 1, PoseWithCovariance(vehicle, np.eye(6) * 1e-6))
    assert result.accepted and estimator.calls == 1
    skipped = pipeline.process(np.zeros((48, 64, 3), np.uint8), 2, vehicle)
    assert not skipped.accepted and "PoseWithCovariance" in skipped.reason and estimator.calls == 1


def test_an_estimator_that_takes_a_camera_gets_the_pipelines():
    seen = []

    class _LensAware:
        bins = RangeEstimator().bins

        def probabilities(self, images, camera=None):
            seen.append(camera)
            return _all_near(images)

    cam_cfg = CameraConfig(width_px=64, height_px=48)
    pipeline = Pipeline(_LensAware(), cam_cfg.camera(), cam_cfg.base_from_sensor(), MapConfig())
    pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, 1.0]), np.eye(6) * 1e-6)
    assert pipeline.process(np.zeros((48, 64, 3), np.uint8), 1, pose).accepted
    assert seen == [pipeline.camera]


def test_an_estimator_of_the_plain_protocol_gets_the_images_alone():
    """Estimators written to the plain protocol (`probabilities(images)`) keep working."""
    estimator = _CallCounter()
    cam_cfg = CameraConfig(width_px=64, height_px=48)
    pipeline = Pipeline(estimator, cam_cfg.camera(), cam_cfg.base_from_sensor(), MapConfig())
    pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, 1.0]), np.eye(6) * 1e-6)
    assert pipeline.process(np.zeros((48, 64, 3), np.uint8), 1, pose).accepted and estimator.calls == 1
