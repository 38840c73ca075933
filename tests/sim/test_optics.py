import math
from dataclasses import replace

import numpy as np
import pytest

from reefmap.geometry.camera import PinholeCamera
from reefmap.geometry.transform import Transform
from reefmap.sim.optics import OpticsConfig, form_image
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import Terrain
from reefmap.sim.water import JERLOV_TYPES, RANGE_TABLE_M, WaterOptics, water_optics

CAMERA = PinholeCamera.from_fov(48, 36, 60.0)
PLAIN = OpticsConfig(
    caustics=False,
    glint=False,
    glare=False,
    lamps=False,
    vignetting=False,
    forward_scatter=False,
    marine_snow=False,
    fish=False,
    sensor_noise=False,
    auto_exposure=False,
    exposure_gain=1.0,
)


def _srgb_to_linear(u8):
    s = u8.astype(np.float64) / 255.0
    return np.where(s <= 0.04045, s / 12.92, ((s + 0.055) / 1.055) ** 2.4)


def _floor(albedo=(0.4, 0.3, 0.2), level=-1.0):
    h = np.full((201, 201), level)
    a = np.broadcast_to(np.asarray(albedo, np.float32), (201, 201, 3)).copy()
    return Terrain(h, a, 0.02, (-2.0, -2.0))


def _down(height=0.0):
    return Transform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, height]))


def _clear_water() -> WaterOptics:
    z = len(RANGE_TABLE_M)
    return WaterOptics(
        "clear", np.ones((z, 3)), np.zeros((z, 3)), np.zeros((z, 3)), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    )


def test_zero_attenuation_returns_the_lit_albedo():
    geometry = TerrainRenderer(_floor()).render(CAMERA, _down())
    cfg = replace(PLAIN, sky_fraction=0.3, sun_elevation_deg=90.0)
    image, _ = form_image(geometry, CAMERA, cfg, np.random.default_rng(0), water=_clear_water())
    # sun straight down on a flat floor: irradiance (1 - sky) + sky = 1, radiance albedo / pi
    expected = np.array([0.4, 0.3, 0.2]) / math.pi
    np.testing.assert_allclose(_srgb_to_linear(image).reshape(-1, 3).mean(axis=0), expected, rtol=0.02)


def test_infinite_range_returns_backscatter_at_infinity():
    water = water_optics("II")
    renderer = TerrainRenderer(_floor(level=-50.0), max_range_m=20.0)  # nothing within reach
    geometry = renderer.render(CAMERA, _down())
    assert not geometry.hit.any()
    image, _ = form_image(geometry, CAMERA, replace(PLAIN, water_type="II"), np.random.default_rng(0))
    expected = water.backscatter_inf * np.exp(-water.kd_per_m * PLAIN.depth_m)
    np.testing.assert_allclose(_srgb_to_linear(image).reshape(-1, 3).mean(axis=0), expected, rtol=0.05, atol=2e-4)


@pytest.mark.parametrize("gain", [0.5, 2.0])
def test_backscatter_gain_scales_the_veiling_light(gain):
    water = water_optics("IB")
    # Nothing within reach: every pixel is veiling light alone, so its linear value scales with the gain.
    geometry = TerrainRenderer(_floor(level=-50.0), max_range_m=20.0).render(CAMERA, _down())
    plain, _ = form_image(geometry, CAMERA, replace(PLAIN, water_type="IB"), np.random.default_rng(0))
    scaled, _ = form_image(
        geometry, CAMERA, replace(PLAIN, water_type="IB", backscatter_gain=gain), np.random.default_rng(0)
    )
    expected = gain * water.backscatter_inf * np.exp(-water.kd_per_m * PLAIN.depth_m)
    np.testing.assert_allclose(_srgb_to_linear(scaled).reshape(-1, 3).mean(axis=0), expected, rtol=0.05, atol=2e-4)
    # A gain of one is the water type's own haze, to the byte.
    same, _ = form_image(
        geometry, CAMERA, replace(PLAIN, water_type="IB", backscatter_gain=1.0), np.random.default_rng(0)
    )
    assert np.array_equal(same, plain)


def test_backscatter_gain_hazes_a_far_floor_more_than_a_near_one():
    cfg = replace(PLAIN, water_type="IB", sun_elevation_deg=90.0)
    for level in (-0.5, -4.0):
        geometry = TerrainRenderer(_floor(level=level)).render(CAMERA, _down())
        lows, highs = (
            _srgb_to_linear(form_image(geometry, CAMERA, replace(cfg, backscatter_gain=g), np.random.default_rng(0))[0])
            for g in (0.5, 2.0)
        )
        added = float((highs - lows).mean())
        assert added > 0
        if level == -0.5:
            near_added = added
    # The veiling light grows with range, so the same gain adds more to the far floor.
    assert added > 3 * near_added


@pytest.mark.parametrize("water_type", JERLOV_TYPES)
def test_contrast_falls_monotonically_with_range(water_type):
    water = water_optics(water_type)
    ranges = np.linspace(0.0, 15.0, 60)
    t = water.transmission(ranges)
    assert np.all(np.diff(t, axis=0) <= 1e-9)
    back = water.backscatter(ranges)
    assert np.all(np.diff(back, axis=0) >= -1e-9)
    # contrast of a white target against black: direct signal over the veil grows weaker with range
    contrast = t / (t + water.backscatter_inf * back + 1e-12)
    assert np.all(np.diff(contrast, axis=0) <= 1e-7)


def test_one_seed_gives_byte_identical_images():
    from reefmap.sim.config import CameraConfig

    pose = CameraConfig(pitch_down_deg=20.0).base_from_sensor()
    geometry = TerrainRenderer(_floor()).render(CAMERA, pose)
    cfg = OpticsConfig()
    a, _ = form_image(geometry, CAMERA, cfg, np.random.default_rng(5), time_s=1.0)
    b, _ = form_image(geometry, CAMERA, cfg, np.random.default_rng(5), time_s=1.0)
    c, _ = form_image(geometry, CAMERA, cfg, np.random.default_rng(6), time_s=1.0)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_every_effect_can_be_switched_and_all_water_types_load():
    geometry = TerrainRenderer(_floor()).render(CAMERA, _down())
    for name in (
        "caustics",
        "glint",
        "glare",
        "lamps",
        "vignetting",
        "forward_scatter",
        "marine_snow",
        "fish",
        "sensor_noise",
        "auto_exposure",
        "sun",
    ):
        cfg = replace(OpticsConfig(), **{name: False})
        image, _ = form_image(geometry, CAMERA, cfg, np.random.default_rng(0))
        assert image.shape == (36, 48, 3) and image.dtype == np.uint8
    for water_type in JERLOV_TYPES:
        assert np.all(np.isfinite(water_optics(water_type).backscatter_inf))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"water_type": "IV"}, "Jerlov"),
        ({"depth_m": -1.0}, "depth_m"),
        ({"max_fish": -1}, "max_fish"),
        ({"backscatter_gain": -0.5}, "backscatter_gain"),
        ({"backscatter_gain": float("nan")}, "backscatter_gain"),
    ],
)
def test_bad_optics_config(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OpticsConfig(**kwargs)
