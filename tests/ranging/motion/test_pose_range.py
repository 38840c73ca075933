"""The range error a relative pose's error gives: the Jacobian against finite differences, a pure scale error
scaling the range, the variance against Monte Carlo, the compiled kernel against its reference, no parallax,
bad covariances."""

from __future__ import annotations

import numpy as np
import pytest

from reefmap.geometry.rotations import matrix_from_axis_angle
from reefmap.geometry.transform import Transform
from reefmap.ranging.motion.pose_range import pose_range_jacobian, pose_range_variance, pose_range_variance_reference

POSE = Transform(matrix_from_axis_angle([0.01, -0.02, 0.03]), np.array([0.05, -0.02, -0.3]))


def _cells(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    rays = rng.normal(size=(count, 3))
    rays[:, 2] = np.abs(rays[:, 2]) + 1.0
    rays /= np.linalg.norm(rays, axis=1)[:, None]
    return rays, rng.uniform(0.5, 4.0, count)


def _triangulated(rays, range_m, pose: Transform, delta: np.ndarray) -> np.ndarray:
    """The range along each reference ray where the perturbed source's ray (the same pixel) meets it, by
    closest approach of the two lines (an independent formula)."""
    in_source = pose.inverse().apply(range_m[:, None] * rays)
    turn = matrix_from_axis_angle(delta[3:])
    centre = turn @ pose.translation_m + delta[:3]
    direction = in_source @ (turn @ pose.rotation).T
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    out = np.empty(len(rays))
    for i, (f, g) in enumerate(zip(rays, direction, strict=True)):
        # minimise |r f - (c + s g)|: [f, -g] [r, s]^T = c in least squares
        out[i] = np.linalg.lstsq(np.stack([f, -g], axis=1), centre, rcond=None)[0][0]
    return out


def test_the_jacobian_matches_finite_differences():
    rays, range_m = _cells(40)
    ranges, jacobian = pose_range_jacobian(rays, range_m, POSE)
    np.testing.assert_allclose(ranges, range_m, rtol=1e-12)
    step = 1e-6
    numeric = np.stack(
        [
            (_triangulated(rays, range_m, POSE, step * e) - _triangulated(rays, range_m, POSE, -step * e)) / (2 * step)
            for e in np.eye(6)
        ],
        axis=1,
    )
    np.testing.assert_allclose(jacobian, numeric, rtol=1e-5, atol=1e-6)


def test_an_error_of_the_step_length_alone_scales_every_range():
    rays, range_m = _cells(30, seed=1)
    t = POSE.translation_m
    along = t / np.linalg.norm(t)
    share = 0.03
    cov = np.zeros((6, 6))
    cov[:3, :3] = (share * np.linalg.norm(t)) ** 2 * np.outer(along, along)
    np.testing.assert_allclose(np.sqrt(pose_range_variance(rays, range_m, POSE, cov)), share * range_m, rtol=1e-9)


def test_the_variance_holds_the_spread_of_perturbed_poses():
    rays, range_m = _cells(12, seed=2)
    sd = np.array([0.004, 0.004, 0.01, 0.002, 0.002, 0.002])  # m and rad: small, so first order holds
    cov = np.diag(sd**2)
    rng = np.random.default_rng(5)
    samples = np.stack([_triangulated(rays, range_m, POSE, rng.normal(0.0, sd)) for _ in range(4000)])
    np.testing.assert_allclose(samples.var(axis=0), pose_range_variance(rays, range_m, POSE, cov), rtol=0.1)


def test_the_compiled_variance_is_the_plain_one():
    rays, range_m = _cells(500, seed=3)
    rays[0] = POSE.translation_m / np.linalg.norm(POSE.translation_m)  # along the baseline: no parallax
    root = np.random.default_rng(4).normal(size=(6, 6)) * [0.01, 0.01, 0.01, 0.002, 0.002, 0.002]
    cov = root @ root.T
    compiled = pose_range_variance(rays, range_m, POSE, cov)
    plain = pose_range_variance_reference(rays, range_m, POSE, cov)
    assert compiled[0] == plain[0] == np.inf
    np.testing.assert_allclose(compiled[1:], plain[1:], rtol=1e-12)


def test_a_ray_along_the_baseline_has_no_finite_variance():
    pose = Transform(np.eye(3), np.array([0.0, 0.0, -0.4]))
    rays = np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]])
    variance = pose_range_variance(rays, np.array([2.0, 2.0]), pose, np.eye(6) * 1e-6)
    assert variance[0] == np.inf and np.isfinite(variance[1]) and variance[1] > 0


@pytest.mark.parametrize(
    ("covariance", "message"),
    [
        (np.eye(5), r"expected shape \(6, 6\)"),
        (np.full((6, 6), np.nan), "contains NaN or inf"),
        (np.triu(np.ones((6, 6))), "not symmetric"),
        (-np.eye(6), "not positive semi-definite"),
    ],
    ids=["shape", "nan", "asymmetric", "negative"],
)
def test_a_bad_covariance_is_refused(covariance, message):
    rays, range_m = _cells(3)
    for variance in (pose_range_variance, pose_range_variance_reference):
        with pytest.raises(ValueError, match=f"pose_range_variance: covariance: {message}"):
            variance(rays, range_m, POSE, covariance)


def test_rays_and_ranges_must_agree():
    rays, range_m = _cells(3)
    with pytest.raises(ValueError, match="3 rays but 2 ranges"):
        pose_range_jacobian(rays, range_m[:2], POSE)
    with pytest.raises(ValueError, match="3 rays but 2 ranges"):
        pose_range_variance(rays, range_m[:2], POSE, np.eye(6))
