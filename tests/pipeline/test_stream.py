"""`map_stream`: the frame loop's counts, its sample frames and their bound."""

import numpy as np
import pytest

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.pipeline.pipeline import Pipeline
from reefmap.pipeline.stream import MAX_SAMPLES, SourceFrame, map_stream, skip_kind
from reefmap.ranging.bins import RangeBins
from reefmap.sim.config import CameraConfig


class _Near:
    """Labels every pixel near (the map gets a floor 2 m ahead)."""

    bins = RangeBins()

    def probabilities(self, images):
        probs = np.zeros((1, 4, *np.asarray(images).shape[:2]), np.float32)
        probs[:, 0] = 1.0
        return probs


def _frames(count, bad_every=0):
    image = np.zeros((48, 64, 3), np.uint8)
    for k in range(count):
        pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [0.02 * k, 0.0, 1.0]), np.eye(6) * 1e-6)
        if bad_every and k % bad_every == bad_every - 1:
            yield SourceFrame(k * 200_000_000, None, None, "frames/x.png: corrupt image (truncated)")
        else:
            yield SourceFrame(k * 200_000_000, image.copy(), pose)


def _pipeline():
    camera = CameraConfig(width_px=64, height_px=48)
    return Pipeline(_Near(), camera.camera(), camera.base_from_sensor(), MapConfig())


def test_counts_skips_by_kind_and_keeps_the_track():
    run = map_stream(_frames(20, bad_every=5), _pipeline(), name="test")
    assert run.frames == 16 and run.skipped == {"corrupt": 4}
    assert run.trajectory_xy_m.shape == (16, 2) and run.first_stamp_ns == 0 and run.last_stamp_ns == 18 * 200_000_000
    assert skip_kind("pose gap of 1.2 s") == "pose gap"


@pytest.mark.parametrize("count", [1, 3, 9, 40, 130])
def test_sample_frames_stay_few_and_spread_over_the_recording(count):
    run = map_stream(_frames(count), _pipeline())
    stamps = [stamp for stamp, _, _ in run.samples]
    assert 1 <= len(stamps) <= 4 and stamps == sorted(stamps) and stamps[0] == 0
    if count >= 9:
        # spread: the last sample lies in the last third of the recording however long it is
        assert stamps[-1] >= (2 * count // 3) * 200_000_000
    assert all(probs.shape == (4, 48, 64) for _, _, probs in run.samples)
    assert MAX_SAMPLES >= 4


def test_a_stream_without_a_usable_frame_is_one_error():
    with pytest.raises(ValueError, match=r"dive: no frame could be mapped \(3 corrupt\)"):
        map_stream(_frames(3, bad_every=1), _pipeline(), name="dive")
