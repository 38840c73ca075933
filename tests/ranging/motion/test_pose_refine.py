"""Relative pose refinement: the epipolar residual and its Jacobian, the fit on exact and noisy matches, its
covariance, the matches on a rendered textured floor, and the detail images under a drifting light pattern."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import tests.textured_floor as floor
from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.rotations import matrix_from_axis_angle
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.map_length import MapLengthConfig, fuse_length, length_from_map
from reefmap.ranging.motion.match_align import detail_image
from reefmap.ranging.motion.plane_sweep import block_rays, grey_blocks
from reefmap.ranging.motion.pose_refine import (
    PoseRefineConfig,
    _fit,
    detail_blocks,
    epipolar_residuals,
    match_cells,
    refine_relative_pose,
    source_windows,
)
from tests.textured_floor import CAMERA, map_from_sensor, render

WIDE = PinholeCamera.from_fov(512, 384, 80.0)


def _step(base: Transform, delta: np.ndarray) -> Transform:
    turn = matrix_from_axis_angle(delta[3:])
    return Transform(turn @ base.rotation, turn @ base.translation_m + delta[:3])


def _scene(seed: int, count: int = 300):
    """Points 1-4 m ahead of a source camera, a forward step of 0.3 m with a small turn, and their rays."""
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-1.5, 1.5, count), rng.uniform(-0.5, 1.5, count), rng.uniform(1, 4, count)])
    truth = Transform.from_ypr(0.01, -0.02, 0.005, [0.02, 0.01, -0.3])
    rays_source = points / np.linalg.norm(points, axis=1, keepdims=True)
    seen = truth.apply(points)
    rays_reference = seen / np.linalg.norm(seen, axis=1, keepdims=True)
    return truth, rays_source, rays_reference


def test_the_epipolar_residual_is_zero_at_the_true_pose_whatever_the_ranges():
    truth, rays_source, rays_reference = _scene(0)
    residual, _ = epipolar_residuals(rays_source, rays_reference, truth.rotation, truth.translation_m)
    assert np.max(np.abs(residual)) < 1e-12
    # a longer step along the same line fits as well: the images do not see the scale
    residual, _ = epipolar_residuals(rays_source, rays_reference, truth.rotation, 1.7 * truth.translation_m)
    assert np.max(np.abs(residual)) < 1e-12


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_epipolar_jacobian_matches_finite_differences(seed):
    truth, rays_source, rays_reference = _scene(seed, 40)
    start = _step(truth, np.random.default_rng(seed).normal(0, [0.01, 0.01, 0.01, 0.003, 0.003, 0.003]))
    _, jacobian = epipolar_residuals(rays_source, rays_reference, start.rotation, start.translation_m)
    numeric = np.empty_like(jacobian)
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-7
        plus, minus = _step(start, e), _step(start, -e)
        numeric[:, j] = (
            epipolar_residuals(rays_source, rays_reference, plus.rotation, plus.translation_m)[0]
            - epipolar_residuals(rays_source, rays_reference, minus.rotation, minus.translation_m)[0]
        ) / 2e-7
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-5, atol=1e-8)


def test_exact_matches_give_the_rotation_and_the_direction_and_the_navigation_keeps_the_length():
    truth, rays_source, rays_reference = _scene(4)
    nav = _step(truth, np.array([0.006, -0.004, 0.003, 0.002, -0.0015, 0.001]))
    # exact matches are worth more than the default's assumed noise: with it the prior keeps 0.002 deg
    config = PoseRefineConfig(residual_sd_px=0.2)
    prior = config.prior_covariance(nav.translation_m, 3)
    refined, _, _, _ = _fit(rays_source, rays_reference, nav, prior, WIDE, config)
    turn = refined.rotation @ truth.rotation.T
    assert math.degrees(np.linalg.norm(Transform(turn, np.zeros(3)).ypr_rad)) < 0.002
    direction = refined.translation_m / np.linalg.norm(refined.translation_m)
    assert (
        np.degrees(np.arccos(np.clip(direction @ truth.translation_m / np.linalg.norm(truth.translation_m), -1, 1)))
        < 0.01
    )
    # the length stays near the navigation's, within its prior
    assert abs(np.linalg.norm(refined.translation_m) - np.linalg.norm(nav.translation_m)) < 0.3 * config.scale_sd


def test_the_covariance_covers_the_error_of_noisy_matches():
    config = PoseRefineConfig()
    sigma = config.residual_sd_px / WIDE.fx_px
    inside = 0
    trials = 500
    for trial in range(trials):
        rng = np.random.default_rng(100 + trial)
        truth, rays_source, rays_reference = _scene(100 + trial, 150)
        prior = config.prior_covariance(truth.translation_m, 3)
        nav = _step(truth, rng.multivariate_normal(np.zeros(6), prior))
        # perturb each reference ray across itself by the match noise
        noise = rng.normal(0, sigma, (len(rays_reference), 3))
        noisy = rays_reference + noise - np.sum(noise * rays_reference, axis=1, keepdims=True) * rays_reference
        noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
        refined, covariance, _, _ = _fit(rays_source, noisy, nav, prior, WIDE, config)
        turn = Transform(refined.rotation @ truth.rotation.T, np.zeros(3))
        error = np.concatenate(
            [refined.translation_m - turn.rotation @ truth.translation_m, _axis_angle(turn.rotation)]
        )
        inside += error @ np.linalg.solve(covariance, error) <= 12.59  # chi-square, 6 dof, 95 %
    assert inside >= 0.95 * trials


def test_false_matches_are_dropped_and_the_pose_fitted_without_them():
    truth, rays_source, rays_reference = _scene(6)
    nav = _step(truth, np.array([0.004, -0.003, 0.002, 0.0015, -0.001, 0.001]))
    config = PoseRefineConfig()
    prior = config.prior_covariance(nav.translation_m, 3)
    sigma = config.residual_sd_px / WIDE.fx_px
    rng = np.random.default_rng(3)
    noisy = rays_reference + rng.normal(0, 0.3 * sigma, rays_reference.shape)
    clean = noisy / np.linalg.norm(noisy, axis=1, keepdims=True)
    # eight matches on the wrong period of a texture: 8-12 px off, all one way
    false = np.arange(0, 80, 10)
    noisy[false] += np.array([1.0, 0.6, 0.0]) * rng.uniform(8, 12, (len(false), 1)) / WIDE.fx_px
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    refined, _, _, kept = _fit(rays_source, noisy, nav, prior, WIDE, config)
    assert not kept[false].any() and kept.sum() >= len(kept) - len(false) - 2
    # as good as the fit of the matches without them (0.005 / 0.006 deg); Huber alone (the first of the fit's two
    # passes) keeps their pull (0.009 deg; seeds 6-10: 1.3-2.6 times the refit's error)
    from reefmap.ranging.motion.pose_refine import HUBER_K, _gauss_newton

    info = np.linalg.inv(prior)
    huber_only = _gauss_newton(
        rays_source, noisy, nav.rotation.copy(), nav.translation_m.copy(), info, sigma, HUBER_K, 5
    )
    error = _rotation_error_deg(refined, truth)
    assert error < _rotation_error_deg(_fit(rays_source, clean, nav, prior, WIDE, config)[0], truth) + 0.001
    assert error < 0.7 * _rotation_error_deg(Transform(huber_only[0], huber_only[1]), truth)


def _axis_angle(rotation):
    angle = math.acos(np.clip((np.trace(rotation) - 1) / 2, -1, 1))
    if angle < 1e-12:
        return np.zeros(3)
    axis = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    return axis / (2 * math.sin(angle)) * angle


def _floor_pair(step_m: float):
    source, reference = map_from_sensor(1.0), map_from_sensor(1.0 + step_m)
    source_image, source_range = render(source)
    reference_image = render(reference)[0]
    uv = block_rays(CAMERA, 2)[0][::2, ::2].reshape(-1, 2)
    range_m = source_range[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    near = np.isfinite(range_m) & (range_m < 2.5)
    truth = reference.inverse() @ source
    return grey_blocks(reference_image, 2), grey_blocks(source_image, 2), uv[near], range_m[near], truth


def test_cells_of_a_textured_floor_are_found_where_they_moved():
    reference, source, uv, range_m, truth = _floor_pair(0.1)
    nav = _step(truth, np.array([0.004, 0.0, 0.0, 0.0, 0.002, 0.0]))
    config = PoseRefineConfig(min_score=0.7)
    # ranges 5 % long place the search off the true match: it still finds it
    found_source, found_reference = match_cells(reference, source, uv, 1.05 * range_m, nav, CAMERA, 2, 5, config)
    assert len(found_source) > 40
    rays = CAMERA.rays(found_source)
    lookup = {tuple(p): r for p, r in zip(uv, range_m, strict=True)}
    ranges = np.array([lookup[tuple(p)] for p in found_source])
    expected = CAMERA.project(truth.apply(rays * ranges[:, None]))
    error = np.linalg.norm(found_reference - expected, axis=1)
    assert np.median(error) < 0.5


def test_a_blank_floor_keeps_the_navigation_pose():
    blank = np.full((48, 64), 0.5)
    uv = block_rays(CAMERA, 2)[0][::2, ::2].reshape(-1, 2)
    nav = Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, -0.1])
    result = refine_relative_pose(blank, blank, uv, np.full(len(uv), 1.5), nav, 3, CAMERA, 2, 5, PoseRefineConfig())
    assert result.status == "few_matches" and result.matches == 0
    assert result.reference_from_source is nav
    np.testing.assert_allclose(result.covariance, PoseRefineConfig().prior_covariance(nav.translation_m, 3))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"search_blocks": 0}, "search_blocks: must be a whole number >= 1"),
        ({"min_score": 1.5}, r"min_score: must lie in \[-1, 1\]"),
        ({"scale_sd": 0.0}, "scale_sd: must be > 0"),
        ({"residual_sd_px": float("nan")}, "residual_sd_px: must be > 0"),
        ({"detail_sd_blocks": -0.5}, "detail_sd_blocks: must be >= 0"),
        ({"align_half_px": -1}, "align_half_px: must be a whole number >= 0"),
        ({"align_half_px": 2.5}, "align_half_px: must be a whole number >= 0"),
        ({"search_blocks": 2.0}, "search_blocks: must be a whole number >= 1, got 2.0"),
        ({"iterations": True}, "iterations: must be a whole number >= 1, got True"),
        ({"max_cells": "400"}, "max_cells: must be a whole number >= 1, got '400'"),
        ({"align_detail_sd_px": 0.0}, "align_detail_sd_px: must be > 0"),
        ({"align_min_score": 2.0}, r"align_min_score: must lie in \[-1, 1\]"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PoseRefineConfig(**kwargs)


def test_mismatched_inputs_are_one_clear_line():
    grey = np.zeros((48, 64))
    with pytest.raises(ValueError, match="need two grey images of one shape"):
        match_cells(
            grey,
            grey[:10],
            np.zeros((3, 2)),
            np.ones(3),
            Transform(np.eye(3), np.zeros(3)),
            CAMERA,
            2,
            5,
            PoseRefineConfig(),
        )
    with pytest.raises(ValueError, match="3 cells but 2 ranges"):
        match_cells(
            grey,
            grey,
            np.zeros((3, 2)),
            np.ones(2),
            Transform(np.eye(3), np.zeros(3)),
            CAMERA,
            2,
            5,
            PoseRefineConfig(),
        )


def test_the_detail_of_a_ramp_is_flat_and_of_a_constant_nothing():
    rows, cols = np.mgrid[0:40, 0:50].astype(np.float64)
    ramp = 0.2 + 0.01 * rows - 0.004 * cols
    # a Gaussian blur keeps a linear ramp (inside the border): its detail is zero there
    np.testing.assert_allclose(detail_blocks(ramp, 1.0)[5:-5, 5:-5], 0.0, atol=1e-12)
    np.testing.assert_allclose(detail_blocks(np.full((8, 9), 0.3), 2.0), 0.0, atol=1e-15)
    assert np.array_equal(detail_blocks(ramp, 0.0), ramp)
    with pytest.raises(ValueError, match="expected \\(h, w\\) grey blocks"):
        detail_blocks(np.zeros((4, 4, 3)), 1.0)
    with pytest.raises(ValueError, match="sd_blocks must be >= 0"):
        detail_blocks(ramp, -1.0)


def _lit(pose: Transform, drift_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The textured floor under a broad light pattern (0.5 m wavelength, +-50 %) moved drift_m over the floor, as
    the caustics of sunlit water move between two frames."""
    image, range_m = render(pose)
    rays = CAMERA.pixel_rays @ pose.rotation.T
    points = pose.translation_m + rays * np.where(np.isfinite(range_m), range_m, 0.0)[..., None]
    light = 1.0 + 0.5 * np.cos(2 * np.pi * (points[..., 0] + points[..., 1] - drift_m) / 0.5)
    return np.clip(image * light[..., None] / 1.5, 0, 255).astype(np.uint8), range_m


def test_the_detail_keeps_a_drifting_light_from_pulling_the_matches():
    source_pose, reference_pose = map_from_sensor(0.0), map_from_sensor(0.2)
    source, source_range = _lit(source_pose, 0.0)
    reference, _ = _lit(reference_pose, 0.04)
    truth = reference_pose.inverse() @ source_pose
    uv = block_rays(CAMERA, 2)[0][::2, ::2].reshape(-1, 2)
    range_m = source_range[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    near = np.isfinite(range_m) & (range_m < 2.5)
    lean = {}
    for sd in (0.0, 1.0):
        grey_reference, grey_source = (detail_blocks(grey_blocks(image, 2), sd) for image in (reference, source))
        found_source, found_reference = match_cells(
            grey_reference, grey_source, uv[near], range_m[near], truth, CAMERA, 2, 5, PoseRefineConfig()
        )
        assert len(found_source) > 100
        residual, _ = epipolar_residuals(
            CAMERA.rays(found_source), CAMERA.rays(found_reference), truth.rotation, truth.translation_m
        )
        lean[sd] = abs(np.mean(residual)) * CAMERA.fx_px
    # the plain blocks follow the light across the epipolar lines (0.31 px here); the detail much less (0.19 px)
    assert lean[0.0] > 0.2 and lean[1.0] < 0.7 * lean[0.0], lean


def _rotation_error_deg(a: Transform, b: Transform) -> float:
    return math.degrees(math.acos(np.clip((np.trace(a.rotation @ b.rotation.T) - 1) / 2, -1, 1)))


def _wide_floor_pair():
    """The textured floor at the pipeline's frame size and blocks, a 0.1 m step: (source and reference grey
    blocks' detail, (reference, source) full-resolution detail, the ranged cells, their ranges, the poses)."""
    # the floor module renders through its CAMERA
    original, floor.CAMERA = floor.CAMERA, WIDE
    try:
        source, reference = map_from_sensor(1.0), map_from_sensor(1.1)
        source_image, reference_image = render(source)[0], render(reference)[0]
    finally:
        floor.CAMERA = original
    uv = block_rays(WIDE, 4)[0][::2, ::2].reshape(-1, 2)
    rays_map = WIDE.rays(uv) @ source.rotation.T
    with np.errstate(divide="ignore"):
        range_m = np.where(rays_map[:, 2] < -1e-6, -source.translation_m[2] / rays_map[:, 2], np.inf)
    near = range_m < 3.0
    blocks = detail_blocks(grey_blocks(reference_image, 4), 1.0), detail_blocks(grey_blocks(source_image, 4), 1.0)
    sd_px = PoseRefineConfig().align_detail_sd_px
    full = detail_image(reference_image, sd_px), detail_image(source_image, sd_px)
    return blocks, full, uv[near], range_m[near], source, reference


def _navigation_off(truth: Transform, seed: int) -> Transform:
    return _step(truth, np.random.default_rng(seed).normal(0, [0.003, 0.003, 0.003, 0.0015, 0.0015, 0.0015]))


def test_matches_aligned_at_full_resolution_refine_the_rotation_on_a_textured_floor():
    blocks, full, uv, range_m, source, reference = _wide_floor_pair()
    truth = reference.inverse() @ source
    config = PoseRefineConfig()
    aligned, plain, nav_errors = [], [], []
    for seed in range(6):
        nav = _navigation_off(truth, seed)
        args = (*blocks, uv, range_m, nav, 3, WIDE, 4, 5, config)
        with_full = refine_relative_pose(*args, full_detail=full)
        assert with_full.status == "refined"
        aligned.append(_rotation_error_deg(with_full.reference_from_source, truth))
        plain.append(_rotation_error_deg(refine_relative_pose(*args).reference_from_source, truth))
        nav_errors.append(_rotation_error_deg(nav, truth))
    # navigation 0.06-0.28 deg off; the block matches' parabola leans toward it (0.12-0.55 deg), the aligned
    # matches 0.005-0.032 deg (seeds 0-7; the navigation's prior holds the plane's weak direction where it is
    # furthest off)
    assert all(a < n for a, n in zip(aligned, nav_errors, strict=True)), (aligned, nav_errors)
    assert max(aligned) < 0.04 and np.median(aligned) < 0.015, aligned
    assert np.median(aligned) < 0.5 * np.median(plain), (aligned, plain)


def test_the_refinement_and_the_map_s_length_recover_a_small_motion_to_a_millimetre_and_a_hundredth_of_a_degree():
    blocks, full, uv, range_m, source, reference = _wide_floor_pair()
    truth = reference.inverse() @ source
    # settings for this floor: its aligned matches are 0.04 px off (median; sim2's 0.45 px is the default's),
    # and it holds no steep faces, so 15-px windows are sound; the map is the floor itself, exact
    config = PoseRefineConfig(residual_sd_px=0.15, align_half_px=7)
    lengths = MapLengthConfig(length_sd=0.002, height_floor_m=0.002)

    def flat(xy):
        return np.zeros(len(xy)), np.full(len(xy), 1e-8)

    for seed in range(8):
        nav = _navigation_off(truth, seed)
        result = refine_relative_pose(*blocks, uv, range_m, nav, 3, WIDE, 4, 5, config, full_detail=full)
        assert result.status == "refined"
        fit = length_from_map(
            result.rays_source, result.rays_reference, result.reference_from_source, reference, flat, lengths
        )
        move, _, fused = fuse_length(result.reference_from_source, result.covariance, fit.length_m, lengths)
        # 0.002-0.007 deg and 0.14-0.30 mm (the navigation: 0.06-0.28 deg, 1-9 mm; the length alone stays off by
        # up to 9 mm)
        assert fused and _rotation_error_deg(move, truth) < 0.01, seed
        assert np.linalg.norm(move.translation_m - truth.translation_m) < 0.001, seed


def test_a_sources_windows_prepared_once_serve_every_reference_alike():
    """The source's part of the matching, kept by the caller, gives every reference the refinement it would
    have prepared itself, bit for bit."""
    config = PoseRefineConfig(min_score=0.7)
    _, source, uv, range_m, _ = _floor_pair(0.1)
    windows = source_windows(source, uv, range_m, CAMERA, 2, 5, config)
    assert 0 < len(windows.uv) <= config.max_cells and windows.points_source.shape == (25 * len(windows.uv), 3)
    for step_m in (0.06, 0.1):
        reference, _, _, _, truth = _floor_pair(step_m)
        nav = _step(truth, np.array([0.003, 0.0, 0.0, 0.0, 0.002, 0.0]))
        own = refine_relative_pose(reference, source, uv, range_m, nav, 2, CAMERA, 2, 5, config)
        kept = refine_relative_pose(reference, source, uv, range_m, nav, 2, CAMERA, 2, 5, config, windows=windows)
        assert own.status == kept.status == "refined"
        np.testing.assert_array_equal(own.reference_from_source.matrix, kept.reference_from_source.matrix)
        np.testing.assert_array_equal(own.covariance, kept.covariance)
    with pytest.raises(ValueError, match="ranges"):
        source_windows(source, uv, range_m[:-1], CAMERA, 2, 5, config)
    with pytest.raises(ValueError, match="another window than 7"):
        refine_relative_pose(reference, source, uv, range_m, nav, 2, CAMERA, 2, 7, config, windows=windows)


def test_a_fit_far_beyond_the_prior_keeps_the_navigation_pose():
    reference, source, uv, range_m, truth = _floor_pair(0.1)
    # the navigation 0.6 deg off in yaw, a prior that claims 0.01 deg and 1 mm: the matches pull the fit 140
    # (squared Mahalanobis) from the navigation's pose, beyond what that prior allows
    nav = _step(truth, np.array([0.0, 0.0, 0.0, 0.0, math.radians(0.6), 0.0]))
    config = PoseRefineConfig(min_score=0.7, rotation_sd_deg=0.01, translation_sd_m=0.001)
    result = refine_relative_pose(reference, source, uv, range_m, nav, 1, CAMERA, 2, 5, config)
    assert result.status == "off_prior" and result.matches >= 30
    assert result.reference_from_source is nav
    np.testing.assert_allclose(result.covariance, config.prior_covariance(nav.translation_m, 1))
    # with a prior that allows the navigation's error, the same matches refine the pose toward the truth
    wide = refine_relative_pose(
        reference, source, uv, range_m, nav, 1, CAMERA, 2, 5, replace(config, rotation_sd_deg=0.5)
    )
    assert wide.status == "refined"
    assert _rotation_error_deg(wide.reference_from_source, truth) < 0.3 * _rotation_error_deg(nav, truth)


def _search_reference(src, ref, cells, predicted, half, radius, min_score):
    """The block search of `pose_refine._search` written plainly: every whole-block shift of the window whose
    blocks all lie inside the reference, each block sampled bilinearly on its own, NCC of the sampled window
    against the source's, the best shift inside the search refined by a parabola in each direction."""
    h, w = ref.shape

    def sample(u, v):
        u0, v0 = min(math.floor(u), w - 2), min(math.floor(v), h - 2)
        fu, fv = u - u0, v - v0
        top = ref[v0, u0] + fu * (ref[v0, u0 + 1] - ref[v0, u0])
        bottom = ref[v0 + 1, u0] + fu * (ref[v0 + 1, u0 + 1] - ref[v0 + 1, u0])
        return top + fv * (bottom - top)

    def parabola(left, mid, right):
        curvature = left - 2.0 * mid + right
        return min(max(0.5 * (left - right) / curvature, -0.5), 0.5) if curvature < 0 else 0.0

    side = 2 * radius + 1
    out = np.full((len(cells), 2), np.nan)
    for i, (c, r) in enumerate(cells):
        patch = src[r - half : r + half + 1, c - half : c + half + 1].ravel()
        patch = patch - patch.mean()
        scores = np.full((side, side), -1.0)
        for a in range(side):
            for b in range(side):
                shifted = predicted[i] + (b - radius, a - radius)
                if shifted.min(axis=0).min() < 0 or shifted[:, 0].max() > w - 1 or shifted[:, 1].max() > h - 1:
                    continue
                values = np.array([sample(u, v) for u, v in shifted])
                values -= values.mean()
                denom = np.linalg.norm(patch) * np.linalg.norm(values)
                if denom > 1e-12:
                    scores[a, b] = patch @ values / denom
        a, b = np.unravel_index(np.argmax(scores), scores.shape)
        if scores[a, b] < min_score or a in (0, side - 1) or b in (0, side - 1):
            continue
        centre = predicted[i, len(patch) // 2]
        out[i] = centre + (
            b - radius + parabola(*scores[a, b - 1 : b + 2]),
            a - radius + parabola(*scores[a - 1 : a + 2, b]),
        )
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_compiled_block_search_matches_the_plain_one(seed):
    from scipy.ndimage import gaussian_filter

    from reefmap.ranging.motion.pose_refine import _search

    rng = np.random.default_rng(seed)
    ref = gaussian_filter(rng.random((40, 56)), 1.0)
    src = np.roll(ref, (1, -2), axis=(0, 1)) + rng.normal(0, 0.01, ref.shape)
    half, radius = 2, 4
    cells = np.column_stack([rng.integers(half, 56 - half, 60), rng.integers(half, 40 - half, 60)])
    offsets = np.stack(np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="xy"), -1)
    shear = rng.uniform(0.9, 1.1, (60, 1, 2))
    predicted = cells[:, None, :] + offsets.reshape(1, -1, 2) * shear + rng.uniform(-1.5, 1.5, (60, 1, 2))
    # windows on whole pixels whose shifts reach the last column and row exactly (the samples' far-edge case)
    predicted[:3] = (offsets.reshape(-1, 2) + (49.0, 33.0))[None]
    compiled = _search(src, ref, cells, predicted, half, radius, 0.5)
    plain = _search_reference(src, ref, cells, predicted, half, radius, 0.5)
    np.testing.assert_array_equal(np.isfinite(compiled[:, 0]), np.isfinite(plain[:, 0]))
    assert np.isfinite(plain[:, 0]).sum() > 20
    np.testing.assert_allclose(compiled, plain, atol=1e-9, equal_nan=True)


def _fit_reference(rays_source, rays_reference, nav, information_prior, sigma, k, iterations):
    """The epipolar fit's Gauss-Newton written plainly with `epipolar_residuals` (as `pose_refine._gauss_newton`)."""

    def robust(z):
        a = np.abs(z)
        return float(np.where(a <= k, 0.5 * z * z, k * a - 0.5 * k * k).sum()), np.where(a <= k, 1.0, k / a)

    rotation, translation, delta = nav.rotation.copy(), nav.translation_m.copy(), np.zeros(6)
    residual, jacobian = epipolar_residuals(rays_source, rays_reference, rotation, translation)
    start = robust(residual / sigma)[0]
    for _ in range(iterations):
        z, jac = residual / sigma, jacobian / sigma
        weight = robust(z)[1]
        hessian = (jac * weight[:, None]).T @ jac + information_prior
        step = -np.linalg.solve(hessian, jac.T @ (weight * z) + information_prior @ delta)
        turn = matrix_from_axis_angle(step[3:])
        rotation, translation, delta = turn @ rotation, turn @ translation + step[:3], delta + step
        residual, jacobian = epipolar_residuals(rays_source, rays_reference, rotation, translation)
        if np.max(np.abs(step)) < 1e-9:
            break
    return rotation, translation, delta, start, robust(residual / sigma)[0] + 0.5 * delta @ information_prior @ delta


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_compiled_epipolar_fit_matches_the_plain_one(seed):
    from reefmap.ranging.motion.pose_refine import HUBER_K, _gauss_newton

    truth, rays_source, rays_reference = _scene(seed)
    rng = np.random.default_rng(seed)
    noisy = rays_reference + rng.normal(0, 0.002, rays_reference.shape)
    noisy[:10] += rng.normal(0, 0.05, (10, 3))  # outliers past the Huber threshold
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    nav = _step(truth, rng.normal(0, [0.01] * 3 + [0.005] * 3))
    prior = PoseRefineConfig().prior_covariance(nav.translation_m, 3)
    info = np.linalg.inv(prior)
    plain = _fit_reference(rays_source, noisy, nav, info, 0.001, HUBER_K, 5)
    compiled = _gauss_newton(rays_source, noisy, nav.rotation.copy(), nav.translation_m.copy(), info, 0.001, HUBER_K, 5)
    for a, b in zip(plain, compiled[:5], strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    assert compiled[4] < compiled[3]  # the fit lowered the cost
