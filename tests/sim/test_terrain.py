import numpy as np
import pytest

from reefmap.sim.terrain import FAMILIES, make_terrain


@pytest.mark.parametrize("family", FAMILIES)
def test_every_family_is_seeded_finite_and_in_range(family):
    extent = (0.0, 6.0, -3.0, 3.0)
    a = make_terrain(family, 3, extent, 0.04)
    b = make_terrain(family, 3, extent, 0.04)
    c = make_terrain(family, 4, extent, 0.04)
    assert np.array_equal(a.heights_m, b.heights_m) and np.array_equal(a.albedo, b.albedo)
    assert not np.array_equal(a.heights_m, c.heights_m)
    assert np.isfinite(a.heights_m).all()
    assert a.albedo.min() >= 0.0 and a.albedo.max() <= 1.0


def test_sand_waves_undulate_at_metre_scale():
    # The family's point: a relief of 0.1-0.6 m crest to trough whose energy sits at 1.5-6 m wavelengths.
    for seed in range(6):
        terrain = make_terrain("sand_waves", seed, (0.0, 24.0, -12.0, 12.0), 0.08)
        h = terrain.heights_m - terrain.heights_m.mean()
        assert 0.03 < h.std() < 0.3
        assert np.abs(h).max() < 0.6
        power = np.abs(np.fft.fft2(h)) ** 2
        kx = np.fft.fftfreq(h.shape[0], 0.08)[:, None]
        ky = np.fft.fftfreq(h.shape[1], 0.08)[None, :]
        wavelength = 1.0 / np.maximum(np.hypot(kx, ky), 1e-9)
        metre_scale = power[(wavelength >= 1.2) & (wavelength <= 12.0)].sum()
        assert metre_scale > 0.7 * power.sum()
