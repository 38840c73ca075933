"""The step's length from the source's ranges: the unit-step ranges against the points, the length recovered
from exact and noisy matches with a variance that holds its error, the Kalman update, the refinement on the
rendered floor, and refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.pose_refine import PoseRefineConfig, refine_relative_pose
from reefmap.ranging.motion.step_length import (
    StepLength,
    fuse_step_length,
    length_agrees,
    step_length_from_ranges,
    unit_step_ranges,
    unit_step_ranges_reference,
)
from tests.textured_floor import CAMERA, floor_pair


def _scene(seed: int, count: int = 300):
    """Points 1-3 m ahead of a source camera, a forward step of 0.25 m with a small turn and a sideways part."""
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-1.2, 1.2, count), rng.uniform(-0.4, 1.2, count), rng.uniform(1, 3, count)])
    truth = Transform.from_ypr(0.01, -0.02, 0.005, [0.03, 0.01, -0.25])
    range_m = np.linalg.norm(points, axis=1)
    seen = truth.apply(points)
    return truth, points / range_m[:, None], seen / np.linalg.norm(seen, axis=1, keepdims=True), range_m


def _longer(pose: Transform, factor: float) -> Transform:
    return Transform(pose.rotation, factor * pose.translation_m)


def test_unit_step_ranges_times_the_length_are_the_ranges():
    truth, rays_source, rays_reference, range_m = _scene(0)
    rho, slope = unit_step_ranges(rays_source, rays_reference, _longer(truth, 3.0))
    # a point within 1 mrad of the epipole has no range
    ok = np.isfinite(rho)
    assert ok.mean() > 0.95 and np.array_equal(ok, np.isfinite(slope))
    np.testing.assert_allclose(rho[ok] * np.linalg.norm(truth.translation_m), range_m[ok], rtol=1e-10)


def test_the_slope_is_how_the_range_follows_the_reference_ray_along_its_epipolar_line():
    truth, rays_source, rays_reference, _ = _scene(1, 50)
    rho, slope = unit_step_ranges(rays_source, rays_reference, truth)
    # independently: move the point along the source ray and measure how far its image turns, along the
    # direction in the epipolar plane (normal u x d) across the reference ray
    u = truth.translation_m / np.linalg.norm(truth.translation_m)
    for i in range(0, 50, 7):
        d = truth.rotation @ rays_source[i]
        across = np.cross(np.cross(u, d), rays_reference[i])
        across /= np.linalg.norm(across)
        if not np.isfinite(rho[i]):
            continue
        for factor in (0.999, 1.001):
            ray = u + rho[i] * factor * d
            angle = math.atan2(ray @ across, ray @ rays_reference[i])
            assert math.log(factor) == pytest.approx(slope[i] * angle, rel=2e-3)


@pytest.mark.parametrize("seed", [7, 8])
def test_the_compiled_ranges_are_the_plain_ones(seed):
    truth, rays_source, rays_reference, _ = _scene(seed, 400)
    rng = np.random.default_rng(seed)
    # noisy rays, some along the baseline and some that meet behind a camera
    noisy = rays_reference + rng.normal(0, 1e-3, rays_reference.shape)
    noisy[:20] = -noisy[:20]
    noisy[20:30] = truth.rotation @ np.array([0.0, 0.0, 1.0])
    rays_source = rays_source.copy()
    rays_source[20:30] = np.array([0.0, 0.0, 1.0])
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    compiled, plain = unit_step_ranges(rays_source, noisy, truth), unit_step_ranges_reference(rays_source, noisy, truth)
    for a, b in zip(compiled, plain, strict=True):
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.isnan(a).sum() >= 20
        np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=1e-7)


def test_a_point_behind_the_camera_or_along_the_baseline_has_no_range():
    pose = Transform(np.eye(3), np.array([0.0, 0.0, -0.2]))
    along = np.array([[0.0, 0.0, 1.0]])
    rho, slope = unit_step_ranges(along, along, pose)
    assert np.isnan(rho[0]) and np.isnan(slope[0])
    # rays that meet behind the reference camera
    rho, _ = unit_step_ranges(np.array([[0.6, 0.0, 0.8]]), np.array([[-0.6, 0.0, 0.8]]), pose)
    assert np.isnan(rho[0])


def test_exact_matches_give_the_true_length():
    truth, rays_source, rays_reference, range_m = _scene(2)
    nav = _longer(truth, 1.04)
    step = step_length_from_ranges(
        rays_source, rays_reference, range_m, np.full(len(range_m), 1e-4), 0.0, nav, 1e-4, 30
    )
    assert step is not None and step.matches > 0.95 * len(range_m)
    assert step.log_ratio == pytest.approx(-math.log(1.04), abs=1e-9)
    moved, _ = fuse_step_length(nav, np.diag([1.0, 1.0, 1.0, 1e-6, 1e-6, 1e-6]), StepLength(step.log_ratio, 1e-12, 1))
    np.testing.assert_allclose(moved.translation_m, truth.translation_m, atol=1e-9)


def test_the_variance_holds_the_error_of_noisy_matches_with_a_common_scale_error():
    truth, rays_source, rays_reference, range_m = _scene(3, 200)
    rng = np.random.default_rng(3)
    angle_sd, range_rel_sd, scale_sd = 3e-4, 0.03, 0.01
    z = []
    for _ in range(400):
        noisy = rays_reference + rng.normal(0, angle_sd / math.sqrt(2), rays_reference.shape)
        noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
        scale = math.exp(rng.normal(0, scale_sd))
        ranges = range_m * scale * np.exp(rng.normal(0, range_rel_sd, len(range_m)))
        step = step_length_from_ranges(
            rays_source, noisy, ranges, (range_rel_sd * ranges) ** 2, scale_sd**2, truth, angle_sd, 30
        )
        z.append(step.log_ratio / math.sqrt(step.var))
    z = np.asarray(z)
    # the ratio's error is the common scale's and the matches' mean: its standard score about 1
    assert 0.8 < np.std(z) < 1.2 and abs(np.mean(z)) < 0.15


def test_outlying_matches_do_not_move_the_length():
    truth, rays_source, rays_reference, range_m = _scene(4)
    ranges = range_m.copy()
    ranges[::5] *= 1.5  # a fifth of the matches on another surface
    step = step_length_from_ranges(rays_source, rays_reference, ranges, (0.02 * ranges) ** 2, 0.0, truth, 1e-4, 30)
    assert abs(step.log_ratio) < 0.01


def test_too_few_usable_matches_give_nothing():
    truth, rays_source, rays_reference, range_m = _scene(5, 40)
    ranges = range_m.copy()
    ranges[:15] = np.nan
    assert step_length_from_ranges(rays_source, rays_reference, ranges, np.full(40, 1e-4), 0.0, truth, 1e-4, 30) is None


def test_the_update_is_the_inverse_variance_mean_of_the_two_lengths():
    pose = Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, -0.2])
    covariance = np.diag([1e-6, 1e-6, (0.03 * 0.2) ** 2, 1e-6, 1e-6, 1e-6])
    moved, updated = fuse_step_length(pose, covariance, StepLength(math.log(1.02), 0.01**2, 100))
    # in metres: the prior's 0.2 m +- 3 %, the measurement's 0.204 m +- 1 %
    prior_var, measured_var = (0.03 * 0.2) ** 2, (0.01 * 0.204) ** 2
    expected = (0.2 / prior_var + 0.204 / measured_var) / (1 / prior_var + 1 / measured_var)
    assert np.linalg.norm(moved.translation_m) == pytest.approx(expected, rel=1e-9)
    assert updated[2, 2] == pytest.approx(1 / (1 / prior_var + 1 / measured_var), rel=1e-9)
    np.testing.assert_allclose(updated[:2, :2], covariance[:2, :2])
    np.testing.assert_array_equal(moved.rotation, pose.rotation)


def test_the_refinement_fixes_a_wrong_step_length_on_the_rendered_floor():
    reference, source, uv, range_m, truth = floor_pair(0.2)
    nav = _longer(truth, 1.03)
    args = (reference, source, uv, range_m, nav, 3, CAMERA, 2, 5, PoseRefineConfig(min_score=0.7))
    var = (0.01 * range_m) ** 2
    fitted = refine_relative_pose(*args, source_range_var_m2=var, source_scale_var=0.0)
    kept = refine_relative_pose(*args)
    length = np.linalg.norm(truth.translation_m)
    assert fitted.status == "refined"
    # the plane leaves the fitted rotation a little off, which the triangulated ranges feel: 0.7 % here
    assert abs(np.linalg.norm(fitted.reference_from_source.translation_m) / length - 1) < 0.01
    assert abs(np.linalg.norm(kept.reference_from_source.translation_m) / length - 1.03) < 0.005
    # the length is now known better than the prior's 3 %
    u = truth.translation_m / length
    assert math.sqrt(u @ fitted.covariance[:3, :3] @ u) / length < 0.01


def test_ranges_far_off_the_navigations_length_are_not_fused():
    reference, source, uv, range_m, truth = floor_pair(0.2)
    nav = _longer(truth, 1.02)
    config = PoseRefineConfig(min_score=0.7)
    args = (reference, source, uv, 0.7 * range_m, nav, 3, CAMERA, 2, 5, config)
    # ranges 30 % short (cells past the sweep's reach whose short peaks alone were kept): 12 prior sds off
    kept = refine_relative_pose(*args, source_range_var_m2=(0.01 * range_m) ** 2, source_scale_var=0.0)
    assert kept.status == "refined" and kept.length == "disagreed"
    length = np.linalg.norm(truth.translation_m)
    assert abs(np.linalg.norm(kept.reference_from_source.translation_m) / length - 1.02) < 0.005
    # the same ranges with the gate opened would have been fused
    opened = refine_relative_pose(
        *args[:-1],
        PoseRefineConfig(min_score=0.7, length_gate_sd=100.0),
        source_range_var_m2=(0.01 * range_m) ** 2,
        source_scale_var=0.0,
    )
    assert opened.length == "fitted"
    assert np.linalg.norm(opened.reference_from_source.translation_m) / length < 0.8


def test_the_gate_is_the_innovation_in_standard_deviations():
    pose = Transform.from_ypr(0.0, 0.0, 0.0, [0.0, 0.0, -0.2])
    covariance = np.diag([1e-6, 1e-6, (0.03 * 0.2) ** 2, 1e-6, 1e-6, 1e-6])
    # innovation 0.2 (e^x - 1); its sd sqrt(0.03^2 + (0.01 e^x)^2) * 0.2
    for log_ratio, inside in ((0.05, True), (0.12, False), (-0.12, False)):
        step = StepLength(log_ratio, 0.01**2, 100)
        z = abs(math.exp(log_ratio) - 1) / math.hypot(0.03, 0.01 * math.exp(log_ratio))
        assert length_agrees(pose, covariance, step, 3.0) == inside == (z <= 3.0)


def test_bad_inputs_are_one_clear_line():
    truth, rays_source, rays_reference, range_m = _scene(6, 40)
    with pytest.raises(ValueError, match="must agree in length"):
        step_length_from_ranges(rays_source, rays_reference, range_m[:5], range_m[:5], 0.0, truth, 1e-4, 3)
    with pytest.raises(ValueError, match="scale_var must be a finite number >= 0"):
        step_length_from_ranges(rays_source, rays_reference, range_m, range_m, -1.0, truth, 1e-4, 3)
    with pytest.raises(ValueError, match="no translation"):
        unit_step_ranges(rays_source, rays_reference, Transform(np.eye(3), np.zeros(3)))
    with pytest.raises(ValueError, match=r"expected a \(6, 6\) covariance"):
        fuse_step_length(truth, np.eye(3), StepLength(0.0, 1e-4, 10))
    with pytest.raises(ValueError, match="variance must be > 0"):
        fuse_step_length(truth, np.eye(6), StepLength(0.0, 0.0, 10))
