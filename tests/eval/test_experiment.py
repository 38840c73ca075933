from dataclasses import replace

import numpy as np
import pytest

from reefmap.eval.experiment import Variant, default_variants, experiment_variants, one_hot, run_experiment
from reefmap.peers.stereo import SgbmStereo
from reefmap.pipeline.motion_sensor import MotionSensorConfig
from reefmap.pipeline.sensor_model import SensorModelConfig
from reefmap.sim.config import SimConfig
from reefmap.sim.scenarios import make_scenario


@pytest.fixture(scope="module")
def small_run():
    sim = SimConfig()
    sim = replace(sim, camera=replace(sim.camera, width_px=160, height_px=120))
    scenario = make_scenario("sim2", 0)
    scenario = replace(scenario, path=scenario.path[:40])
    stereo = SgbmStereo(sim.camera.camera(), sim.camera.stereo_baseline_m, num_disparities=48)
    variants = [
        Variant("oracle", labels="oracle"),
        Variant("oracle_true_pose", labels="oracle", pose="true"),
        Variant("stereo", labels="stereo"),
        Variant("oracle_no_cleanup", labels="oracle", visibility_cleanup=False),
    ]
    return run_experiment(scenario, sim, None, variants, stereo_ranges=stereo, progress=False)


def test_oracle_labels_map_the_transect_within_centimetres(small_run):
    metrics = small_run.metrics()
    assert small_run.frames == 40
    # with the true pose only the labels' quantisation is left (measured 1.0 cm); the drifting estimate adds
    # its error (2.8 cm) and widens the bounds to contain it
    assert metrics["oracle_true_pose"]["transect_max_abs_error_m"] < 0.02
    assert metrics["oracle"]["transect_max_abs_error_m"] < 0.05
    assert metrics["oracle"]["transect_bounds_containment"] > 0.95
    # and they reproduce the swell's relief along it, not a flat floor (measured 0.90 and 1.01 here)
    assert metrics["oracle"]["transect_relief_gain"] > 0.8
    assert metrics["oracle_true_pose"]["transect_relief_gain"] == pytest.approx(1.0, abs=0.05)
    for name in ("oracle", "oracle_true_pose"):
        m = metrics[name]
        assert m["frames"] == 40 and m["frames_skipped"] == 0
        assert m["transect_cells"] > 20
        assert m["transect_bounds_containment"] > 0.8
        for key in ("rmse_m", "mae_m", "max_abs_error_m", "coverage", "bounds_containment", "mean_bound_width_m"):
            assert np.isfinite(m[key]), key
        assert set(m["cross_sections"]) == {"y=0.0", "y=0.5", "y=1.0"}
    # the drifting estimate can only add error and uncertainty
    assert metrics["oracle"]["mean_bound_width_m"] >= metrics["oracle_true_pose"]["mean_bound_width_m"]


def test_visibility_cleanup_is_chosen_per_variant(small_run):
    by_name = {r.variant.name: r for r in small_run.variants}
    assert by_name["oracle"].pipeline.map_config.visibility_cleanup
    assert not by_name["oracle_no_cleanup"].pipeline.map_config.visibility_cleanup
    # on undulating terrain, crests hide the flank behind them: without the cleanup, points put there by
    # grazing rays stay, so the map can only be as good or worse
    metrics = small_run.metrics()
    assert metrics["oracle_no_cleanup"]["max_abs_error_m"] >= metrics["oracle"]["max_abs_error_m"] - 1e-9


def test_stereo_labels_map_too(small_run):
    m = small_run.metrics()["stereo"]
    assert m["observed_cells"] > 100 and m["transect_cells"] > 0
    assert small_run.timings_s["stereo_s"] > 0


def test_variants_and_inputs_are_checked():
    scenario = make_scenario("sim2", 0)
    with pytest.raises(ValueError, match="no variants"):
        run_experiment(scenario, SimConfig(), None, [])
    with pytest.raises(ValueError, match="duplicate"):
        run_experiment(scenario, SimConfig(), None, [Variant("a", labels="oracle"), Variant("a", labels="oracle")])
    with pytest.raises(ValueError, match="estimator"):
        run_experiment(scenario, SimConfig(), None, [Variant("m")])
    with pytest.raises(ValueError, match="stereo_ranges"):
        run_experiment(scenario, SimConfig(), None, [Variant("s", labels="stereo")])
    with pytest.raises(ValueError, match="labels"):
        Variant("x", labels="lidar")
    with pytest.raises(ValueError, match="pose"):
        Variant("x", pose="gps")
    names = [v.name for v in default_variants()]
    assert "paper" in names and "default" in names and "stereo_sgbm" in names and len(set(names)) == len(names)


def test_one_hot_marks_invalid_labels_nan():
    probs = one_hot(np.array([[0, 3], [255, 1]]), 4)
    assert probs.shape == (4, 2, 2)
    np.testing.assert_array_equal(probs[:, 0, 0], [1, 0, 0, 0])
    assert np.all(np.isnan(probs[:, 1, 0]))


def test_a_given_config_runs_in_the_default_and_every_variant_compared_with_it():
    sensor = SensorModelConfig(smoothing_px=3)
    motion = MotionSensorConfig()
    motion = replace(motion, sweep=replace(motion.sweep, lags_frames=(2, 4)))
    chosen = {v.name: v for v in experiment_variants(sensor, motion, visibility_cleanup=True)}
    for name in ("default", "default_no_cleanup", "default_true_pose", "color_cast", "default_no_refine"):
        assert chosen[name].sensor == sensor and chosen[name].motion.sweep.lags_frames == (2, 4), name
    assert chosen["default_true_pose"].pose == "true" and chosen["color_cast"].color_cast
    assert not chosen["default_no_refine"].motion.posterior.refine.enabled
    assert chosen["default_true_pose"].visibility_cleanup and not chosen["default_no_cleanup"].visibility_cleanup
    # the class-edge and oracle rows keep their own settings
    assert not chosen["classes"].motion.enabled and chosen["classes"].sensor == SensorModelConfig()
    without = {v.name: v for v in experiment_variants(sensor, motion, visibility_cleanup=False)}
    assert not without["default"].visibility_cleanup and not without["default_true_pose"].visibility_cleanup
