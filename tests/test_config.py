from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from reefmap.config import ConfigError, config_from_dict, config_to_dict, require_count
from reefmap.io.config import load_config, save_config
from reefmap.mapping.config import MapConfig
from reefmap.ranging.network.train import TrainConfig


def test_defaults_and_round_trip(tmp_path):
    cfg = config_from_dict(MapConfig, {"resolution_m": 0.05, "length_m": [4, 3]})
    assert cfg.resolution_m == 0.05 and cfg.length_m == (4.0, 3.0)
    assert cfg.resolved_min_horizontal_variance_m2 == pytest.approx(0.025**2)
    path = save_config(cfg, tmp_path / "map.yaml")
    assert load_config(MapConfig, path) == cfg
    assert config_to_dict(cfg)["length_m"] == [4.0, 3.0]


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"resolutoin_m": 0.1}, "unknown key.*resolutoin_m"),
        ({"resolution_m": "fine"}, "MapConfig.resolution_m: expected a number"),
        ({"resolution_m": -1.0}, "resolution_m"),
        ({"length_m": [1, 2, 3]}, "expected 2 values"),
        ({"max_variance_m2": 1e-7}, "must exceed"),
        ({"mahalanobis_threshold": True}, "expected a number"),
        ({"fusion_lower_quantile": 0.9, "fusion_upper_quantile": 0.1}, "quantiles"),
    ],
)
def test_bad_values_are_named(data, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(MapConfig, data)


def test_yaml_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(MapConfig, tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("resolution_m: [unclosed\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: invalid YAML"):
        load_config(MapConfig, bad)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("colour: red\n")
    with pytest.raises(ConfigError, match=r"unknown\.yaml: .*unknown key"):
        load_config(MapConfig, unknown)
    with pytest.raises(ConfigError, match="top level"):
        config_from_dict(MapConfig, [1, 2])


def test_nested_and_optional_fields():
    @dataclass(frozen=True)
    class Inner:
        value: float = 1.0

    @dataclass(frozen=True)
    class Outer:
        inner: Inner = Inner()
        name: str | None = None
        flags: tuple[bool, ...] = ()

    out = config_from_dict(Outer, {"inner": {"value": 2}, "flags": [True, False]})
    assert out == Outer(Inner(2.0), None, (True, False))
    with pytest.raises(ConfigError, match=r"Outer.inner: unknown key"):
        config_from_dict(Outer, {"inner": {"nope": 1}})


CONFIGS = Path(__file__).parents[1] / "configs"


def test_every_config_in_configs_is_a_training_config():
    assert {p.name for p in CONFIGS.rglob("*.yaml")} >= {"train_shipped.yaml"}
    assert all(p.name.startswith("train_") for p in CONFIGS.rglob("*.yaml"))


@pytest.mark.parametrize("path", sorted(CONFIGS.rglob("*.yaml")), ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_config_loads(path):
    cfg = load_config(TrainConfig, path)
    assert cfg.max_minutes <= 75  # the recipe must fit its 90-minute budget
    # every recipe but the one that measures the channels' absence keeps the pixel-position input
    assert cfg.model.position_input == (path.name != "train_no_position.yaml")


def test_a_partial_nested_section_keeps_every_default_it_does_not_name():
    """The motion sensor's sweep defaults differ from MotionStereoConfig's own: a section naming one key
    (here with its default value) changes nothing."""
    from reefmap.pipeline.config import PipelineConfig

    config = config_from_dict(PipelineConfig, {"motion": {"sweep": {"lags_frames": [3, 6]}}})
    assert config == PipelineConfig()
    assert config.motion.sweep.max_range_m == 6.0 and config.motion.sweep.hypotheses == 40
    changed = config_from_dict(PipelineConfig, {"motion": {"sweep": {"hypotheses": 40}}})
    assert changed.motion.sweep == replace(PipelineConfig().motion.sweep, hypotheses=40)
    assert changed.motion.max_range_m == PipelineConfig().motion.max_range_m


def test_modes_are_choices_the_loader_checks():
    from reefmap.pipeline.config import PipelineConfig
    from reefmap.sim.config import SimConfig

    assert config_from_dict(PipelineConfig, {"sensor": {"pixels": "all"}}).sensor.pixels == "all"
    with pytest.raises(ConfigError, match=r"PipelineConfig.sensor.pixels: 'edges' unknown; use one of 'top_edge'"):
        config_from_dict(PipelineConfig, {"sensor": {"pixels": "edges"}})
    with pytest.raises(ConfigError, match="range_source: True unknown"):
        config_from_dict(PipelineConfig, {"sensor": {"range_source": True}})
    with pytest.raises(ConfigError, match="water_type: 'IV' unknown"):
        config_from_dict(SimConfig, {"optics": {"water_type": "IV"}})


def test_the_resolved_pipeline_config_is_what_a_pipeline_runs_and_is_stable():
    from reefmap.pipeline.config import PipelineConfig

    config = PipelineConfig()
    resolved = config.resolved()
    assert resolved.map.min_support_scans == config.motion.confirm_scans
    assert resolved.resolved() == resolved
    off = config_from_dict(PipelineConfig, {"motion": {"enabled": False}})
    assert off.resolved() == off


def test_every_saved_default_config_loads_again(tmp_path):
    """Infinity is accepted where it is the field's default (classes_beyond_m: none), and only there."""
    from reefmap.pipeline.config import PipelineConfig
    from reefmap.sim.config import SimConfig

    for cls in (PipelineConfig, SimConfig, TrainConfig, MapConfig):
        path = save_config(cls(), tmp_path / f"{cls.__name__}.yaml")
        assert load_config(cls, path) == cls()
    with pytest.raises(ConfigError, match="finite"):
        config_from_dict(MapConfig, {"resolution_m": float("inf")})
    with pytest.raises(ConfigError, match="finite"):
        config_from_dict(PipelineConfig, {"motion": {"classes_beyond_m": float("nan")}})


def test_an_exponent_without_a_decimal_point_is_a_number(tmp_path):
    """PyYAML (YAML 1.1) reads 1e-6 as a string; a float field takes it as the number it means."""
    path = tmp_path / "map.yaml"
    path.write_text("resolution_m: 5e-2\nmin_variance_m2: 1E-5\n")
    cfg = load_config(MapConfig, path)
    assert cfg.resolution_m == 0.05 and cfg.min_variance_m2 == 1e-5
    with pytest.raises(ConfigError, match="expected a number, got 'fine'"):
        config_from_dict(MapConfig, {"resolution_m": "fine"})
    with pytest.raises(ConfigError, match="expected an integer"):
        config_from_dict(MapConfig, {"min_support_scans": "1e1"})


def test_a_config_file_fills_in_from_given_defaults(tmp_path):
    from reefmap.ranging.network.train import TrainConfig, finetune_config

    path = tmp_path / "ft.yaml"
    path.write_text("epochs: 3\nmodel: {dropout: 0.1}\n")
    cfg = load_config(TrainConfig, path, defaults=finetune_config())
    assert cfg.epochs == 3 and cfg.keep == "last" and cfg.learning_rate == finetune_config().learning_rate
    assert cfg.model.dropout == 0.1 and cfg.model.input_stride == 4
    path.write_text("epoch: 3\n")
    with pytest.raises(ConfigError, match="epoch"):
        load_config(TrainConfig, path, defaults=finetune_config())


@pytest.mark.parametrize("value", [3, np.int64(3), np.int32(7)])
def test_a_count_of_any_integral_type_passes(value):
    require_count("section.count", value, 3)


@pytest.mark.parametrize("value", [True, 3.0, "3", 2, np.int64(-1)])
def test_a_count_that_is_not_a_whole_number_at_least_the_bound_is_refused(value):
    with pytest.raises(ValueError, match=r"section\.count: must be a whole number >= 3"):
        require_count("section.count", value, 3)
