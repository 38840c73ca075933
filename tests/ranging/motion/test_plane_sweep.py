"""Plane sweep of a frame against earlier ones: ranges of a rendered textured floor, its score, its errors."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.cli import main
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.plane_sweep import (
    MotionStereoConfig,
    grey_blocks,
    plane_sweep,
    range_errors_by_band,
    window_ncc,
)
from tests.textured_floor import CAMERA, map_from_sensor, render


def _sweep(moves_m=(0.25, 0.5), gain: float = 1.0, config: MotionStereoConfig | None = None):
    reference = map_from_sensor(1.0)
    image, range_m = render(reference)
    sources = [map_from_sensor(1.0 - d) for d in moves_m]
    images = [render(s, gain)[0] for s in sources]
    moves = [s.inverse() @ reference for s in sources]
    cfg = config or MotionStereoConfig(downsample=1, window_px=5)
    return plane_sweep(image, images, moves, CAMERA, cfg), range_m


def test_a_textured_floor_gets_its_ranges():
    result, truth = _sweep()
    # within 2.5 m: farther, the point-sampled pattern aliases and the frames stop matching
    floor = np.isfinite(truth) & (truth < 2.5)
    kept = floor & np.isfinite(result.range_m)
    assert kept.sum() > 0.7 * floor.sum()
    relative = np.abs(result.range_m[kept] - truth[kept]) / truth[kept]
    assert np.median(relative) < 0.015 and np.percentile(relative, 90) < 0.04
    # open water is blank: nothing is kept there but where a window reaches down onto the floor at the horizon
    rows = np.arange(truth.shape[0])[:, None]
    horizon = np.argmax(np.isfinite(truth), axis=0)[None, :]
    assert np.any(rows < horizon - 3)
    assert not np.any(np.isfinite(result.range_m[rows < horizon - 3]))


def test_a_brighter_or_darker_source_frame_matches_the_same():
    """NCC ignores a brightness gain between the frames (the lamps move with the vehicle)."""
    base, _ = _sweep()
    darker, _ = _sweep(gain=0.7)
    both = np.isfinite(base.range_m) & np.isfinite(darker.range_m)
    assert both.sum() > 0.8 * np.isfinite(base.range_m).sum()
    assert np.median(np.abs(base.range_m[both] - darker.range_m[both])) < 0.01


def test_a_wrong_relative_pose_gives_wrong_ranges():
    """The sweep is only as good as the relative pose: 8 % too short a baseline puts the floor 8 % nearer."""
    reference = map_from_sensor(1.0)
    image, truth = render(reference)
    source = map_from_sensor(0.5)
    wrong = map_from_sensor(0.54)  # the source believed 0.46 m behind instead of 0.5 m
    cfg = MotionStereoConfig(downsample=1, window_px=5)
    result = plane_sweep(image, [render(source)[0]], [wrong.inverse() @ reference], CAMERA, cfg)
    kept = np.isfinite(result.range_m) & np.isfinite(truth) & (truth < 2.5)
    ratio = np.median(result.range_m[kept] / truth[kept])
    assert ratio == pytest.approx(0.92, abs=0.02)


def test_blank_frames_give_no_ranges():
    blank = np.full((CAMERA.height_px, CAMERA.width_px, 3), 90, dtype=np.uint8)
    move = map_from_sensor(0.5).inverse() @ map_from_sensor(1.0)
    result = plane_sweep(blank, [blank], [move], CAMERA, MotionStereoConfig(downsample=2))
    assert result.range_m.shape == (48, 64) and not np.any(np.isfinite(result.range_m))
    # block centres in full-image pixels: block (0, 0) of 2 x 2 pixels is centred at (0.5, 0.5)
    assert tuple(result.pixels_uv[0, 0]) == (0.5, 0.5) and tuple(result.pixels_uv[-1, -1]) == (126.5, 94.5)


def test_downsampled_sweep_still_ranges_the_floor():
    result, truth = _sweep(config=MotionStereoConfig(downsample=2, window_px=5))
    blocks = truth.reshape(48, 2, 64, 2).mean(axis=(1, 3))
    kept = np.isfinite(result.range_m) & np.isfinite(blocks) & (blocks < 2.5)
    assert kept.sum() > 400
    assert np.median(np.abs(result.range_m[kept] - blocks[kept]) / blocks[kept]) < 0.02


def _slow_ncc(ref: np.ndarray, src: np.ndarray, row: int, col: int, half: int) -> float:
    a = ref[row - half : row + half + 1, col - half : col + half + 1].ravel()
    b = src[row - half : row + half + 1, col - half : col + half + 1].ravel()
    a, b = a - a.mean(), b - b.mean()
    return float(a @ b / np.sqrt((a @ a) * (b @ b)))


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 9).filter(lambda w: w % 2 == 1))
def test_window_ncc_matches_a_loop_over_windows(seed, window):
    rng = np.random.default_rng(seed)
    ref = rng.random((20, 24))
    src = 0.6 * ref + 0.4 * rng.random((20, 24)) + 0.1
    ncc, var = window_ncc(ref, src, window)
    half = window // 2
    for row, col in [(half, half), (10, 12), (19 - half, 23 - half)]:
        assert ncc[row, col] == pytest.approx(_slow_ncc(ref, src, row, col, half), abs=1e-9)
        patch = ref[row - half : row + half + 1, col - half : col + half + 1]
        assert var[row, col] == pytest.approx(patch.var(), abs=1e-9)
    # a window matched with a brighter, higher-contrast copy of itself scores 1
    assert np.allclose(window_ncc(ref, 2.0 * ref + 0.3, window)[0][half:-half, half:-half], 1.0)


def test_grey_blocks_are_block_means_of_the_grey_image():
    image = np.zeros((4, 6, 3), dtype=np.uint8)
    image[:2, :2] = (255, 0, 0)  # grey 1/3
    image[2:, 4:] = 255
    blocks = grey_blocks(image, 2)
    assert blocks.shape == (2, 3)
    assert blocks[0, 0] == pytest.approx(1 / 3) and blocks[1, 2] == pytest.approx(1.0) and blocks[0, 1] == 0
    with pytest.raises(ValueError, match="not divisible by downsample 4"):
        grey_blocks(image, 4)
    with pytest.raises(ValueError, match=r"expected \(H, W, 3\) uint8"):
        grey_blocks(image.astype(np.float32), 2)


def test_range_errors_by_band_by_hand():
    truth = np.array([1.0, 1.5, 2.5, 2.5, 3.5, np.inf, np.nan])
    estimate = np.array([1.05, np.nan, 2.3, 2.55, 3.5, 5.0, 1.0])
    bands = range_errors_by_band(estimate, truth, (0.5, 2.0, 3.0, 4.0))
    assert bands["0.5-2"] == {
        "pixels": 2,
        "kept_share": 0.5,
        "median_abs_error_m": 0.05,
        "within_0p1m_share": 1.0,
        "bias_m": 0.05,
    }
    assert bands["2-3"]["median_abs_error_m"] == pytest.approx(0.125)
    assert bands["2-3"]["bias_m"] == pytest.approx(-0.075)
    assert bands["2-3"]["within_0p1m_share"] == 0.5 and bands["3-4"]["median_abs_error_m"] == 0.0
    empty = range_errors_by_band(np.array([np.nan]), np.array([1.0]), (0.5, 2.0))["0.5-2"]
    assert empty["kept_share"] == 0.0 and empty["median_abs_error_m"] is None
    with pytest.raises(ValueError, match="shapes differ"):
        range_errors_by_band(estimate[:3], truth)
    with pytest.raises(ValueError, match="must increase"):
        range_errors_by_band(estimate, truth, (2.0, 1.0))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"lags_frames": ()}, "lags_frames"),
        ({"lags_frames": (0,)}, "lags_frames"),
        ({"lags_frames": (3, 3)}, "repeated lag"),
        ({"downsample": 0}, "downsample"),
        ({"min_range_m": 2.0, "max_range_m": 1.0}, "min_range_m, max_range_m"),
        ({"max_range_m": float("inf")}, "min_range_m, max_range_m"),
        ({"hypotheses": 2}, "hypotheses"),
        ({"window_px": 4}, "window_px"),
        ({"min_score": 1.5}, "min_score"),
        ({"min_texture": float("nan")}, "min_texture"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MotionStereoConfig(**kwargs)


def test_bad_inputs_are_one_clear_line():
    image, _ = render(map_from_sensor(1.0))
    move = Transform(np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="no source images"):
        plane_sweep(image, [], [], CAMERA)
    with pytest.raises(ValueError, match="1 source images but 2 transforms"):
        plane_sweep(image, [image], [move, move], CAMERA)
    with pytest.raises(ValueError, match=r"source_images\[0\]: expected shape \(96, 128, 3\)"):
        plane_sweep(image, [image[:48]], [move], CAMERA)
    with pytest.raises(ValueError, match=r"source_from_reference\[0\]: expected a Transform"):
        plane_sweep(image, [image], [np.eye(4)], CAMERA)


def test_the_cli_scores_a_simulated_sequence(tmp_path, capsys):
    data = tmp_path / "sim2"
    assert main(["simulate", "scenario", "sim2", "--out", str(data), "--frames", "8", "--no-progress"]) == 0
    out = tmp_path / "ms"
    capsys.readouterr()
    assert main(["evaluate", "motion-stereo", str(data), "--out", str(out), "--lags", "2,4", "--every", "3"]) == 0
    printed = capsys.readouterr().out
    assert "motion-stereo, true pose: median |range error| 0.45-2 m:" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["reference_frames"] == 2 and metrics["lags_frames"] == [2, 4]  # frames 4 and 7
    near = metrics["true_pose"]["0.45-2"]
    assert near["pixels"] > 1000 and near["kept_share"] > 0.05
    # the true poses range the near floor to a few centimetres
    assert near["median_abs_error_m"] < 0.05
    assert set(metrics["estimated_pose"]) == set(metrics["true_pose"]) == set(metrics["estimated_pose_refined"])


def test_the_cli_refuses_what_it_cannot_score(tmp_path, capsys):
    data = tmp_path / "sim2"
    assert main(["simulate", "scenario", "sim2", "--out", str(data), "--frames", "4", "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "motion-stereo", str(data), "--out", str(tmp_path / "o"), "--lags", "5"]) == 2
    assert "need more than 5" in capsys.readouterr().err
    assert main(["evaluate", "motion-stereo", str(data), "--out", str(tmp_path / "o"), "--lags", "a"]) == 2
    assert "--lags: comma-separated integers" in capsys.readouterr().err
    meta = json.loads((data / "metadata.json").read_text())
    del meta["scenario"]
    (data / "metadata.json").write_text(json.dumps(meta))
    assert main(["evaluate", "motion-stereo", str(data), "--out", str(tmp_path / "o")]) == 2
    assert "not a frame sequence" in capsys.readouterr().err


@pytest.mark.parametrize("distortion", [(0.0,) * 5, (-0.12, 0.03, 0.001, -0.002, 0.0)])
def test_the_compiled_sweep_matches_the_plain_one(distortion):
    camera = replace(CAMERA, distortion=distortion)
    reference = map_from_sensor(1.0)
    image = render(reference)[0]
    sources = [map_from_sensor(0.8), map_from_sensor(0.55)]
    images = [render(s)[0] for s in sources]
    moves = [s.inverse() @ reference for s in sources]
    # a slightly wrong second move, so that the sources disagree somewhere, and a sweep reaching past the frame
    moves[1] = Transform.from_ypr(0.01, -0.02, 0.005, [0.0, 0.0, 0.0]) @ moves[1]
    cfg = MotionStereoConfig(downsample=2, window_px=5, hypotheses=24, min_range_m=0.3)
    fast = plane_sweep(image, images, moves, camera, cfg)
    slow = plane_sweep(image, images, moves, camera, cfg, reference_kernel=True)
    np.testing.assert_allclose(fast.score, slow.score, atol=1e-9)
    np.testing.assert_array_equal(np.isfinite(fast.range_m), np.isfinite(slow.range_m))
    np.testing.assert_allclose(fast.range_m, slow.range_m, atol=1e-9)
    assert np.isfinite(fast.range_m).sum() > 100


def test_inactive_blocks_are_not_ranged_and_the_rest_as_without_a_mask():
    reference = map_from_sensor(1.0)
    image = render(reference)[0]
    source = map_from_sensor(0.6)
    cfg = MotionStereoConfig(downsample=2, window_px=5, hypotheses=24)
    args = (image, [render(source)[0]], [source.inverse() @ reference], CAMERA, cfg)
    full = plane_sweep(*args)
    active = np.zeros((48, 64), dtype=bool)
    active[30:40, 10:50] = True
    for reference_kernel in (False, True):
        part = plane_sweep(*args, active=active, reference_kernel=reference_kernel)
        assert not np.any(np.isfinite(part.range_m[~active])) and np.all(part.score[~active] == -1.0)
        np.testing.assert_allclose(part.score[active], full.score[active], atol=1e-9)
        np.testing.assert_allclose(part.range_m[active], full.range_m[active], atol=1e-9)
    assert np.isfinite(full.range_m[active]).sum() > 20
    nothing = plane_sweep(*args, active=np.zeros((48, 64), dtype=bool))
    assert not np.any(np.isfinite(nothing.range_m)) and np.all(nothing.score == -1.0)
    with pytest.raises(ValueError, match=r"active: expected shape \(48, 64\)"):
        plane_sweep(*args, active=active[:10])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lags_frames": ()}, "lags_frames: need one or more positive whole numbers"),
        ({"lags_frames": (3, 3)}, "lags_frames: repeated lag"),
        ({"downsample": 0}, "downsample: must be a whole number >= 1, got 0"),
        ({"downsample": 2.0}, "downsample: must be a whole number >= 1, got 2.0"),
        ({"hypotheses": True}, "hypotheses: must be a whole number >= 3, got True"),
        ({"window_px": 4}, "window_px: must be odd and >= 3"),
        ({"window_px": 5.0}, "window_px: must be a whole number >= 3, got 5.0"),
        ({"min_range_m": 8.0}, "min_range_m, max_range_m: need 0 < min < max < inf"),
        ({"min_texture": float("nan")}, "min_texture: must be finite and >= 0"),
    ],
)
def test_bad_sweep_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        MotionStereoConfig(**kwargs)
