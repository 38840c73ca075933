"""The navigation's steps filtered by a constant-velocity Kalman filter (`reefmap.geometry.steps`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.steps import StepFilter, StepFilterConfig, TrackedPose, step_covariance
from reefmap.geometry.transform import PoseWithCovariance, Transform

DT_NS = 200_000_000  # 5 Hz, as the simulator's frames
STEP_SD_M = 0.004  # the simulator's drift: 4 mm of white error on each step


def _navigation(true_positions, yaws, rng, step_sd=STEP_SD_M, growth=None):
    """Poses whose positions are the truth plus a random walk of `step_sd` a step, with the variance growing by
    `growth` (default step_sd^2) a step; (poses, the truth's transforms)."""
    growth = step_sd**2 if growth is None else growth
    walk = np.cumsum(rng.normal(0.0, step_sd, (len(true_positions), 3)), axis=0) if step_sd else 0 * true_positions
    poses, truth = [], []
    for k, (p, yaw) in enumerate(zip(true_positions, yaws, strict=True)):
        rotation = matrix_from_ypr(yaw, 0.0, 0.0)
        truth.append(Transform(rotation, p))
        cov = np.diag([1e-6 + growth * k] * 3 + [1e-6] * 3)
        poses.append(PoseWithCovariance(Transform(rotation, p + walk[k]), cov))
    return poses, truth


def _run(poses, config=None):
    steps = StepFilter(config)
    tracked = []
    for k, pose in enumerate(poses):
        t = steps.propose(k * DT_NS, pose)
        steps.accept(t)
        tracked.append(t)
    return steps, tracked


def _straight(n, speed_m_s=0.4):
    x = np.arange(n) * speed_m_s * DT_NS * 1e-9
    return np.stack([x, 0 * x, 1.0 + 0 * x], axis=1), np.zeros(n)


def test_off_the_track_is_the_navigation_and_its_step_error_the_covariance_growth():
    poses, _ = _navigation(*_straight(10), np.random.default_rng(0))
    _, tracked = _run(poses, StepFilterConfig(enabled=False))
    for pose, t in zip(poses, tracked, strict=True):
        assert t.track_from_base is pose.transform and t.velocity_cov is None
    np.testing.assert_allclose(step_covariance(tracked[9], tracked[6]), np.diag([3 * STEP_SD_M**2] * 3), atol=1e-15)


def test_on_a_steady_course_the_filtered_steps_err_less_and_their_covariance_covers_the_error():
    lag = 3
    errors_nav, errors_track, mahalanobis = [], [], []
    for seed in range(20):
        poses, truth = _navigation(*_straight(80), np.random.default_rng(seed))
        _, tracked = _run(poses)
        for k in range(40, 80):
            true_step = truth[k].translation_m - truth[k - lag].translation_m
            nav_step = poses[k].transform.translation_m - poses[k - lag].transform.translation_m
            step = tracked[k].track_from_base.translation_m - tracked[k - lag].track_from_base.translation_m
            errors_nav.append(nav_step - true_step)
            errors_track.append(step - true_step)
            cov = step_covariance(tracked[k], tracked[k - lag])
            mahalanobis.append(float((step - true_step) @ np.linalg.solve(cov, step - true_step)))
    rms_nav = np.sqrt(np.mean(np.square(errors_nav), axis=0))
    rms_track = np.sqrt(np.mean(np.square(errors_track), axis=0))
    # surge and sway: a slow velocity walk averages the steps' white noise over many frames
    assert np.all(rms_track[:2] < 0.45 * rms_nav[:2])
    # heave: its walk lets a climb start at once, so the filter keeps most of the navigation's steps
    assert rms_track[2] < rms_nav[2]
    # the 3-degree chi-square's 0.95 quantile
    assert np.mean(np.array(mahalanobis) <= 7.81) >= 0.95


def test_a_depth_measured_absolutely_beside_dead_reckoned_x_and_y_is_filtered_with_its_own_noise():
    # a DVL's x and y wander with a growing covariance; a pressure sensor's depth errs by 1.5 cm, white, at a
    # constant variance (no growth), so its steps err by about 2 cm where the growth claims them exact
    lag, depth_sd = 3, 0.015
    errors_nav, errors_track, mahalanobis, restarts = [], [], [], 0
    for seed in range(10):
        rng = np.random.default_rng(seed)
        poses, truth = _navigation(*_straight(80), rng)
        depth_error = rng.normal(0.0, depth_sd, len(poses))
        for k, p in enumerate(poses):
            translation = p.transform.translation_m.copy()
            translation[2] = truth[k].translation_m[2] + depth_error[k]
            cov = p.covariance.copy()
            cov[2, 2] = depth_sd**2
            poses[k] = PoseWithCovariance(Transform(p.transform.rotation, translation), cov)
        steps, tracked = _run(poses)
        restarts += sum(steps.restarts.values())
        for k in range(40, 80):
            true_step = truth[k].translation_m - truth[k - lag].translation_m
            errors_nav.append(poses[k].transform.translation_m[2] - poses[k - lag].transform.translation_m[2])
            step = tracked[k].track_from_base.translation_m - tracked[k - lag].track_from_base.translation_m
            errors_track.append(step[2] - true_step[2])
            cov = step_covariance(tracked[k], tracked[k - lag])
            mahalanobis.append(float((step - true_step) @ np.linalg.solve(cov, step - true_step)))
    assert restarts <= 3  # the gate's 0.1 % of false alarms over 790 steps: the depth's noise is no jump
    assert np.sqrt(np.mean(np.square(errors_track))) < 0.3 * np.sqrt(np.mean(np.square(errors_nav)))
    assert np.mean(np.array(mahalanobis) <= 7.81) >= 0.95


def test_a_turn_at_a_steady_speed_is_followed_in_the_vehicles_own_axes():
    n, speed, yaw_rate = 80, 0.4, math.radians(10.0)  # a full circle in 36 s
    t = np.arange(n) * DT_NS * 1e-9
    radius = speed / yaw_rate
    yaws = yaw_rate * t
    positions = np.stack([radius * np.sin(yaws), radius * (1 - np.cos(yaws)), 1.0 + 0 * t], axis=1)
    poses, truth = _navigation(positions, yaws, np.random.default_rng(3))
    _, tracked = _run(poses)
    errors = []
    for k in range(30, n):
        true_step = truth[k].translation_m - truth[k - 3].translation_m
        step = tracked[k].track_from_base.translation_m - tracked[k - 3].track_from_base.translation_m
        errors.append(step - true_step)
    nav = [
        poses[k].transform.translation_m
        - poses[k - 3].transform.translation_m
        - (truth[k].translation_m - truth[k - 3].translation_m)
        for k in range(30, n)
    ]
    assert np.sqrt(np.mean(np.square(errors))) < 0.6 * np.sqrt(np.mean(np.square(nav)))
    # the mean error along the turn stays small beside the step (no lag of a map-frame velocity)
    assert np.all(np.abs(np.mean(errors, axis=0)) < 0.0015)


def test_a_navigation_that_claims_exact_steps_keeps_them():
    poses, _ = _navigation(*_straight(20), np.random.default_rng(1), growth=0.0)
    steps, tracked = _run(poses)
    for k in range(3, 20):
        step = tracked[k].track_from_base.translation_m - tracked[k - 3].track_from_base.translation_m
        nav = poses[k].transform.translation_m - poses[k - 3].transform.translation_m
        np.testing.assert_allclose(step, nav, atol=1e-9)
    # from the first step on they are exact, so the map's length is left out for each (`navigation_certain`)
    for k in range(1, 20):
        np.testing.assert_allclose(step_covariance(tracked[k], tracked[k - 1]), 0.0, atol=1e-15)
    assert steps.restarts == {"gap": 0, "jump": 0, "fix": 0}


def test_a_jump_a_fix_and_a_gap_restart_the_velocity_and_are_counted():
    positions, yaws = _straight(30)
    poses, _ = _navigation(positions, yaws, np.random.default_rng(2))
    # frame 10 jumps 0.3 m sideways (the navigation's covariance still grows: a thrust change or a bad fix)
    for k in range(10, 30):
        p = poses[k]
        poses[k] = PoseWithCovariance(
            Transform(p.transform.rotation, p.transform.translation_m + [0, 0.3, 0]), p.covariance
        )
    # frame 20 is fixed: its covariance falls back to the start's
    fixed = np.diag([1e-6] * 6)
    poses[20] = PoseWithCovariance(poses[20].transform, fixed)
    for k in range(21, 30):
        poses[k] = PoseWithCovariance(poses[k].transform, fixed + np.diag([STEP_SD_M**2 * (k - 20)] * 3 + [0] * 3))
    steps = StepFilter()
    tracked = []
    for k, pose in enumerate(poses):
        stamp = k * DT_NS + (2 * 10**9 if k >= 25 else 0)  # 2.2 s between frames 24 and 25
        t = steps.propose(stamp, pose)
        steps.accept(t)
        tracked.append(t)
    assert steps.restarts == {"gap": 1, "jump": 1, "fix": 1}
    # after the jump the track takes the step as measured: it follows the navigation's jump in full
    jump = tracked[10].track_from_base.translation_m - tracked[9].track_from_base.translation_m
    assert abs(jump[1] - 0.3) < 0.02


def test_propose_leaves_the_filter_as_it_was_until_accept():
    poses, _ = _navigation(*_straight(6), np.random.default_rng(4))
    steps, _ = _run(poses[:5])
    first = steps.propose(5 * DT_NS, poses[5])
    again = steps.propose(5 * DT_NS, poses[5])
    np.testing.assert_array_equal(first.track_from_base.translation_m, again.track_from_base.translation_m)
    with pytest.raises(ValueError, match="propose"):
        steps.accept(TrackedPose.of_navigation(6 * DT_NS, poses[5]))
    with pytest.raises(ValueError, match="stamp_ns"):
        steps.propose(4 * DT_NS, poses[5])


@pytest.mark.parametrize(
    "field, value",
    [("velocity_walk_m_s", (0.002, 0.002)), ("velocity_walk_m_s", (0.0, 1.0, 1.0)), ("gate_chi2", float("nan"))],
)
def test_bad_settings_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"motion.steps.{field}"):
        StepFilterConfig(**{field: value})


@settings(max_examples=25, deadline=None)
@given(
    offset=st.tuples(*[st.floats(-100, 100)] * 3),
    yaw=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 2**16),
)
def test_the_steps_do_not_depend_on_where_the_map_frame_lies(offset, yaw, seed):
    poses, _ = _navigation(*_straight(12), np.random.default_rng(seed))
    moved = Transform(matrix_from_ypr(yaw, 0.0, 0.0), np.asarray(offset))
    rotation6 = np.zeros((6, 6))
    rotation6[:3, :3] = rotation6[3:, 3:] = moved.rotation
    elsewhere = [PoseWithCovariance(moved @ p.transform, rotation6 @ p.covariance @ rotation6.T) for p in poses]
    _, tracked = _run(poses)
    _, tracked_elsewhere = _run(elsewhere)
    for k in range(3, 12):
        step = tracked[k].track_from_base.translation_m - tracked[k - 3].track_from_base.translation_m
        step_elsewhere = (
            tracked_elsewhere[k].track_from_base.translation_m - tracked_elsewhere[k - 3].track_from_base.translation_m
        )
        np.testing.assert_allclose(moved.rotation @ step, step_elsewhere, atol=1e-9)
