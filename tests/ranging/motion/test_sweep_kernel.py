"""The plane sweep's compiled kernel against the plain reference: per-source score curves on the cell grid."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import uniform_filter

from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.plane_sweep import MotionStereoConfig, block_rays, grey_blocks, sweep_scores
from reefmap.ranging.motion.sweep_kernel import box_mean
from tests.textured_floor import CAMERA, map_from_sensor, render


def _inputs(camera, downsample: int):
    reference = map_from_sensor(1.0)
    sources = [map_from_sensor(0.8), map_from_sensor(0.55)]
    moves = [s.inverse() @ reference for s in sources]
    # a slightly wrong second move, so that the sources disagree somewhere
    moves[1] = Transform.from_ypr(0.01, -0.02, 0.005, [0.0, 0.0, 0.0]) @ moves[1]
    reference_grey = grey_blocks(render(reference)[0], downsample)
    source_greys = [grey_blocks(render(s)[0], downsample) for s in sources]
    return reference_grey, source_greys, moves, block_rays(camera, downsample)[1]


@pytest.mark.parametrize("stride", [1, 2, 3])
@pytest.mark.parametrize("distortion", [(0.0,) * 5, (-0.12, 0.03, 0.001, -0.002, 0.0)])
def test_cell_scores_match_the_plain_sweep(stride, distortion):
    camera = replace(CAMERA, distortion=distortion)
    cfg = MotionStereoConfig(downsample=2, window_px=5, hypotheses=16, min_range_m=0.3)
    reference, sources, moves, rays = _inputs(camera, 2)
    args = (reference, sources, moves, rays, cfg.hypotheses_m, camera, cfg)
    fast, fast_var = sweep_scores(*args, stride=stride)
    slow, slow_var = sweep_scores(*args, stride=stride, reference_kernel=True)
    cells = (-(-48 // stride), -(-64 // stride))
    assert fast.shape == (2, 16, *cells) and fast_var.shape == cells
    np.testing.assert_allclose(fast, slow, atol=1e-9)
    np.testing.assert_allclose(fast_var, slow_var, atol=1e-12)
    # the sweep reaches past the frame (-1: unseen) and matches the floor (near 1) somewhere
    assert np.any(fast == -1.0) and np.any(fast > 0.95)


def test_a_wider_window_matches_too():
    cfg = MotionStereoConfig(downsample=2, window_px=7, hypotheses=8)
    reference, sources, moves, rays = _inputs(CAMERA, 2)
    args = (reference, sources, moves, rays, cfg.hypotheses_m, CAMERA, cfg)
    np.testing.assert_allclose(
        sweep_scores(*args, stride=2)[0], sweep_scores(*args, stride=2, reference_kernel=True)[0], atol=1e-9
    )


def test_bad_grids_and_strides_are_refused():
    cfg = MotionStereoConfig(downsample=2)
    reference, sources, moves, rays = _inputs(CAMERA, 2)
    with pytest.raises(ValueError, match="stride: must be a whole number >= 1, got 0"):
        sweep_scores(reference, sources, moves, rays, cfg.hypotheses_m, CAMERA, cfg, stride=0)
    with pytest.raises(ValueError, match="need a block grid of at least 2 x 2"):
        sweep_scores(reference[:1], [s[:1] for s in sources], moves, rays[:1], cfg.hypotheses_m, CAMERA, cfg)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(0, 4), st.integers(2, 12), st.integers(2, 12))
def test_box_mean_is_scipys_uniform_filter_with_edge_replication(seed, half, h, w):
    image = np.random.default_rng(seed).random((h, w))
    np.testing.assert_allclose(box_mean(image, half), uniform_filter(image, 2 * half + 1, mode="nearest"), atol=1e-12)
