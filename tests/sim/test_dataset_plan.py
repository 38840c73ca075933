"""The training-frame planner: per-frame parameters follow from (seed, index), and the sunless share."""

from dataclasses import asdict

import numpy as np
import pytest

from reefmap.sim.config import SimConfig
from reefmap.sim.dataset_plan import frame_config, plan_frame
from reefmap.sim.frames import frame_rng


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
