"""The training-frame planner: per-frame parameters follow from (seed, index), the sunless share and the haze range."""

from dataclasses import asdict, replace

import numpy as np
import pytest

from reefmap.sim.config import SimConfig
from reefmap.sim.dataset_plan import (
    ALTITUDE_RANGE_M,
    PITCH_DOWN_RANGE_DEG,
    VEHICLE_AREA_M,
    CameraEnvelope,
    check_terrain_extent,
    frame_config,
    frame_pose,
    plan_frame,
    terrain_extent,
)
from reefmap.sim.frames import frame_rng
from reefmap.sim.render import TerrainRenderer
from reefmap.sim.terrain import Terrain


def test_plan_is_deterministic_per_seed_and_index():
    assert plan_frame(1, 17) == plan_frame(1, 17)
    assert plan_frame(1, 17) != plan_frame(2, 17)
    # Frames of one terrain share it; the next ten frames get another.
    assert plan_frame(1, 10).terrain_seed == plan_frame(1, 19).terrain_seed != plan_frame(1, 20).terrain_seed


def test_sunless_share_changes_nothing_but_the_sun():
    for index in range(40):
        sunny, mixed = asdict(plan_frame(1, index)), asdict(plan_frame(1, index, sunless_fraction=0.5))
        assert sunny.pop("sun") is True
        mixed.pop("sun")
        assert sunny == mixed


def test_field_of_view_range_changes_nothing_but_the_lens():
    envelope = CameraEnvelope(horizontal_fov_deg=(35.0, 100.0))
    fovs = []
    for index in range(300):
        plain, wide = asdict(plan_frame(1, index)), asdict(plan_frame(1, index, envelope=envelope))
        assert plain.pop("horizontal_fov_deg") is None
        fovs.append(wide.pop("horizontal_fov_deg"))
        assert plain == wide
    fovs = np.array(fovs)
    assert np.all((fovs >= 35.0) & (fovs <= 100.0))
    # Uniform on [35, 100]: mean 67.5, sd 18.8 (300 draws: sd of the mean 1.1).
    assert abs(fovs.mean() - 67.5) < 4.0
    plan = plan_frame(1, 3, envelope=envelope)
    cfg = frame_config(SimConfig(), plan, frame_rng(1, 3, 13))
    assert cfg.camera.horizontal_fov_deg == plan.horizontal_fov_deg
    assert frame_config(SimConfig(), plan_frame(1, 3), frame_rng(1, 3, 13)).camera.horizontal_fov_deg == 80.0


def test_altitude_and_pitch_ranges_take_the_same_draws():
    envelope = CameraEnvelope(altitude_m=(0.3, 3.0), pitch_down_deg=(-5.0, 90.0 - 1.0))
    for index in range(100):
        plain, wide = plan_frame(2, index), plan_frame(2, index, envelope=envelope)
        # The same uniform draw mapped onto the wider range: the same share of the way along it.
        share = (plain.altitude_m - ALTITUDE_RANGE_M[0]) / (ALTITUDE_RANGE_M[1] - ALTITUDE_RANGE_M[0])
        assert wide.altitude_m == pytest.approx(0.3 + share * 2.7)
        share = (plain.pitch_down_deg - PITCH_DOWN_RANGE_DEG[0]) / (PITCH_DOWN_RANGE_DEG[1] - PITCH_DOWN_RANGE_DEG[0])
        assert wide.pitch_down_deg == pytest.approx(-5.0 + share * 94.0)
        assert replace(wide, altitude_m=plain.altitude_m, pitch_down_deg=plain.pitch_down_deg) == plain
    assert CameraEnvelope().is_default and not envelope.is_default


@pytest.mark.parametrize(
    ("field", "pair"),
    [
        ("altitude_m", (0.0, 1.0)),
        ("altitude_m", (2.0, 1.0)),
        ("pitch_down_deg", (-80.0, 10.0)),
        ("pitch_down_deg", (10.0, 90.0)),
        ("horizontal_fov_deg", (5.0, 90.0)),
        ("horizontal_fov_deg", (40.0, float("nan"))),
    ],
)
def test_bad_envelope_is_refused(field, pair):
    with pytest.raises(ValueError, match=field):
        CameraEnvelope(**{field: pair})


def test_sunless_share_is_drawn_per_frame():
    suns = np.array([plan_frame(4, i, sunless_fraction=0.3).sun for i in range(2000)])
    # Binomial(2000, 0.3): sd of the share 0.010.
    assert abs((~suns).mean() - 0.3) < 0.04
    assert all(not plan_frame(4, i, sunless_fraction=1.0).sun for i in range(50))
    assert all(plan_frame(4, i, sunless_fraction=0.0).sun for i in range(50))


def test_sunless_frame_is_lit_by_its_lamps_alone():
    base = SimConfig()
    for index in range(30):
        plan = plan_frame(1, index, sunless_fraction=1.0)
        sunny = frame_config(base, plan_frame(1, index), frame_rng(1, index, 13))
        dark = frame_config(base, plan, frame_rng(1, index, 13))
        assert not dark.optics.sun and not dark.optics.caustics and dark.optics.lamps
        # Everything else as the sunlit frame of the same index would have had it.
        assert dark.optics.lamp_power == sunny.optics.lamp_power
        assert dark.optics.exposure_target == sunny.optics.exposure_target
        assert dark.camera == sunny.camera


@pytest.mark.parametrize("share", [-0.1, 1.5, float("nan")])
def test_bad_sunless_share_is_refused(share):
    with pytest.raises(ValueError, match="sunless_fraction"):
        plan_frame(1, 0, sunless_fraction=share)


def test_haze_range_changes_nothing_but_the_haze():
    gains = []
    for index in range(200):
        plain, hazy = asdict(plan_frame(1, index)), asdict(plan_frame(1, index, backscatter_gain_range=(0.5, 2.0)))
        assert plain.pop("backscatter_gain") == 1.0
        gains.append(hazy.pop("backscatter_gain"))
        assert plain == hazy
    gains = np.array(gains)
    assert np.all((gains >= 0.5) & (gains <= 2.0))
    # Log-uniform on [0.5, 2]: log2 of the gain uniform on [-1, 1] (mean 0, sd 0.577; 200 draws: sd of mean 0.04).
    assert abs(np.log2(gains).mean()) < 0.15
    assert abs(np.log2(gains).std() - 1 / np.sqrt(3)) < 0.1
    assert plan_frame(1, 5, backscatter_gain_range=(0.7, 0.7)).backscatter_gain == 0.7


def test_planned_haze_reaches_the_optics():
    plan = plan_frame(2, 3, backscatter_gain_range=(0.5, 2.0))
    cfg = frame_config(SimConfig(), plan, frame_rng(2, 3, 13))
    assert cfg.optics.backscatter_gain == plan.backscatter_gain != 1.0


@pytest.mark.parametrize("gain_range", [(0.0, 1.0), (2.0, 1.0), (-1.0, 1.0), (1.0, float("inf")), (float("nan"), 1.0)])
def test_bad_haze_range_is_refused(gain_range):
    with pytest.raises(ValueError, match="backscatter_gain_range"):
        plan_frame(1, 0, backscatter_gain_range=gain_range)


@pytest.mark.parametrize("y_m, yaw_deg, reach_m", [(0.0, 0.0, 14.0), (1.5, 40.0, 9.5), (-1.5, -40.0, 9.5)])
def test_training_floor_does_not_end_in_view(y_m, yaw_deg, reach_m):
    """From the planner's farthest-forward place, highest and least pitched, the training terrain still has
    floor wherever an endless flat floor would be seen within 6.5 m, and along the camera's axis within
    `reach_m` (14 m looking straight ahead, 9.5 m at the largest yaw from the side): its cut edge must not be
    a cue the network can learn (docs/dataset.md, "Terrain extent")."""
    camera_cfg = replace(SimConfig().camera, pitch_down_deg=PITCH_DOWN_RANGE_DEG[0], width_px=128, height_px=96)
    plan = replace(plan_frame(1, 0), x_m=VEHICLE_AREA_M[1], y_m=y_m, yaw_deg=yaw_deg, altitude_m=ALTITUDE_RANGE_M[1])
    map_from_sensor = frame_pose(plan, 0.0) @ camera_cfg.base_from_sensor()
    x0, x1, y0, y1 = terrain_extent()
    training = Terrain.from_array(np.zeros((int((x1 - x0) / 0.25) + 1, int((y1 - y0) / 0.25) + 1)), 0.25, (x0, y0))
    endless = Terrain.from_array(np.zeros((481, 481)), 0.25, (-60.0, -60.0))
    seen = TerrainRenderer(training, 20.0).render(camera_cfg.camera(), map_from_sensor).range_m
    floor = TerrainRenderer(endless, 20.0).render(camera_cfg.camera(), map_from_sensor).range_m
    near = floor <= 6.5
    assert near.any() and np.allclose(seen[near], floor[near], atol=1e-3)
    column = floor[:, camera_cfg.width_px // 2]
    ahead = column <= reach_m
    centre = seen[:, camera_cfg.width_px // 2]
    assert column[ahead].max() > reach_m - 2.0 and np.allclose(centre[ahead], column[ahead], atol=1e-3)


def test_planned_places_lie_in_the_vehicle_area():
    x0, x1, y0, y1 = VEHICLE_AREA_M
    plans = [plan_frame(1, i) for i in range(200)]
    assert all(x0 <= p.x_m <= x1 and y0 <= p.y_m <= y1 for p in plans)
    assert max(p.x_m for p in plans) > x1 - 0.1 and min(p.y_m for p in plans) < y0 + 0.1


def test_terrain_extent_must_hold_the_vehicle_area():
    assert check_terrain_extent(terrain_extent()) == terrain_extent()
    assert check_terrain_extent([-1, 9, -4, 4]) == (-1.0, 9.0, -4.0, 4.0)  # the shipped model's terrains
    x0, x1, y0, y1 = VEHICLE_AREA_M
    assert check_terrain_extent((x0 - 0.5, x1 + 0.5, y0 - 0.5, y1 + 0.5))  # just enough
    for bad, words in [
        ((x0 - 0.4, 9, -4, 4), "vehicle's area"),
        ((-1, 9, -4, y1 + 0.4), "vehicle's area"),
        ((9, -1, -4, 4), "X0 < X1"),
        ((-1, 9, 4, -4), "X0 < X1"),
        ((-1, 9, -4, float("nan")), "four finite"),
        ((-1, 9, -4), "four finite"),
    ]:
        with pytest.raises(ValueError, match=words):
            check_terrain_extent(bad, "extent")
