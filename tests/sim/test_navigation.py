"""DVL + AHRS dead reckoning: no error without noise, each error source grows as its figure says, the
covariance is consistent (NEES), the presets are ordered and bad settings are refused."""

import math
from dataclasses import replace

import numpy as np
import pytest

from reefmap.geometry.rotations import ypr_from_matrix
from reefmap.sim.navigation import NAV_PRESETS, DeadReckoningConfig, dead_reckoning_estimates, nav_preset
from reefmap.sim.trajectory import nees, transect

PATH = transect((0, 0, 1), (12, 0, 1), 0.4, 5.0)
SILENT = DeadReckoningConfig(
    velocity_scale_sd=0.0,
    velocity_noise_m_s=0.0,
    velocity_bias_walk_m_s_per_sqrt_s=0.0,
    heading_drift_sd_deg_min=0.0,
    initial_heading_sd_deg=0.0,
    attitude_jitter_sd_deg=0.0,
    roll_pitch_sd_deg=0.0,
    depth_sd_m=0.0,
    initial_sd_m=0.0,
)


def _final_errors(cfg: DeadReckoningConfig, seeds: int = 100) -> np.ndarray:
    """(seeds, 4): x, y, z and yaw errors at the path's end."""
    out = []
    for seed in range(seeds):
        est = dead_reckoning_estimates(PATH, cfg, np.random.default_rng(seed))[-1].transform
        true = PATH[-1].map_from_base
        yaw = ypr_from_matrix(est.rotation)[0] - ypr_from_matrix(true.rotation)[0]
        out.append([*(est.translation_m - true.translation_m), yaw])
    return np.array(out)


def test_without_errors_the_estimate_is_the_truth():
    for true, est in zip(PATH, dead_reckoning_estimates(PATH, SILENT, np.random.default_rng(0)), strict=True):
        np.testing.assert_allclose(est.transform.matrix, true.map_from_base.matrix, atol=1e-12)


def test_the_scale_error_grows_with_the_distance():
    errors = _final_errors(replace(SILENT, velocity_scale_sd=0.01))
    # 12 m along x: the error is along the track, 1 % of the distance
    assert np.std(errors[:, 0]) / 12.0 == pytest.approx(0.01, rel=0.25)
    np.testing.assert_allclose(errors[:, 1:], 0.0, atol=1e-9)


def test_the_heading_drifts_at_its_rate_and_turns_the_track():
    errors = _final_errors(replace(SILENT, heading_drift_sd_deg_min=1.0))
    minutes = 30.0 / 60.0  # 12 m at 0.4 m/s
    assert math.degrees(np.std(errors[:, 3])) / minutes == pytest.approx(1.0, rel=0.25)
    # a heading error growing linearly with time moves the end across the track by rate x t^2 / 2 x speed
    np.testing.assert_allclose(errors[:, 1], 0.4 * errors[:, 3] * 30.0 / 2.0, rtol=0.05, atol=1e-4)


def test_the_depth_error_does_not_grow():
    cfg = replace(SILENT, depth_sd_m=0.01)
    assert np.std(_final_errors(cfg)[:, 2]) == pytest.approx(0.01, rel=0.25)
    est = dead_reckoning_estimates(PATH, cfg, np.random.default_rng(0))
    assert est[1].covariance[2, 2] == est[-1].covariance[2, 2] == pytest.approx(1e-4)


@pytest.mark.parametrize("name", list(NAV_PRESETS))
def test_the_covariance_is_consistent_on_a_straight_track(name):
    """Mean NEES of a 6-D Gaussian error is 6 (here within 15 % at the middle and the end of the track)."""
    values = []
    for seed in range(100):
        est = dead_reckoning_estimates(PATH, NAV_PRESETS[name], np.random.default_rng(seed))
        values += [nees(PATH[k].map_from_base, est[k]) for k in (75, 150)]
    assert np.mean(values) == pytest.approx(6.0, rel=0.15)


def test_the_presets_are_ordered_by_relative_pose_error():
    """The relative translation error three frames apart (what a plane sweep sees) grows from good to poor."""
    medians = []
    for cfg in NAV_PRESETS.values():
        errors = []
        for seed in range(10):
            est = dead_reckoning_estimates(PATH, cfg, np.random.default_rng(seed))
            for k in range(3, len(PATH), 10):
                true = PATH[k - 3].map_from_base.inverse() @ PATH[k].map_from_base
                moved = est[k - 3].transform.inverse() @ est[k].transform
                errors.append(np.linalg.norm(moved.translation_m - true.translation_m))
        medians.append(np.median(errors))
    assert medians[0] < medians[1] < medians[2]


def test_bad_settings_and_names_are_refused():
    with pytest.raises(ValueError, match=r"nav\.velocity_scale_sd: must be a finite number >= 0"):
        DeadReckoningConfig(velocity_scale_sd=-0.1)
    with pytest.raises(ValueError, match=r"nav\.depth_correlation_s: must be > 0"):
        DeadReckoningConfig(depth_correlation_s=0.0)
    with pytest.raises(ValueError, match="unknown preset 'perfect'; one of good, typical, poor"):
        nav_preset("perfect")
    with pytest.raises(ValueError, match="strictly increasing"):
        dead_reckoning_estimates([PATH[1], PATH[0]], SILENT, np.random.default_rng(0))
