"""Per-channel water coefficients for the Akkaynak-Treibitz image formation model, from Jerlov water types.

Spectral absorption a(l), scattering b(l) and diffuse attenuation Kd(l) come from the PyPI package `jerlov`
(source "solonenko2015": M. G. Solonenko and C. D. Mobley, "Inherent optical properties of Jerlov water
types", Appl. Opt. 54, 5392-5401 (2015); Kd there was inverted from Jerlov's tables). The wideband,
range-dependent coefficients follow D. Akkaynak and T. Treibitz, "A revised underwater image formation
model", CVPR 2018: with the beam attenuation c = a + b and a camera channel response S_c,
    direct:      T_c(z) = int S_c E rho e^(-c z) / int S_c E rho      (beta^D_c = -ln T_c(z) / z)
    backscatter: F_c(z) = int S_c Binf (1 - e^(-c z)) / int S_c Binf  (beta^B_c = -ln(1 - F_c(z)) / z)
so the two coefficients differ per channel and vary with range, as that paper shows for real water.
Binf(l) = k b_b / (a + b_b) E(l) / pi with b_b = 0.0183 b (Petzold's average particle phase function) and
k = 3, the ratio of horizontal path radiance to upwelling radiance for a forward-looking camera (chosen so that
water in Jerlov IB at 5 m looks like open water in reef survey video; an assumption, not a measurement).
Forward scatter (after J. S. Jaffe, "Computer modeling and the design of optimal underwater imaging systems",
IEEE J. Ocean. Eng. 15(2), 1990): light scattered by small angles still reaches the camera near its true
direction; its share is the difference between attenuation with a + b/2 (half of the scattering, the narrow
forward lobe of Petzold's phase function) and with c, and the image blurs it.
Sensor response: Gaussians at 600 / 540 / 460 nm (sd 30 nm), close to machine-vision RGB filters.
"""

from __future__ import annotations

import typing
import warnings
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np
from numpy.typing import NDArray

__all__ = ["JERLOV_TYPES", "WaterOptics", "water_optics"]

JerlovType = Literal["I", "IA", "IB", "II", "III", "1C", "3C", "5C", "7C", "9C"]
JERLOV_TYPES: tuple[str, ...] = typing.get_args(JerlovType)
WAVELENGTHS_NM = np.arange(400.0, 701.0, 5.0)
CHANNEL_CENTRES_NM = (600.0, 540.0, 460.0)
CHANNEL_SD_NM = 30.0
BACKSCATTER_RATIO = 0.0183
PATH_RADIANCE_GAIN = 3.0
RANGE_TABLE_M = np.linspace(0.0, 30.0, 121)


@dataclass(frozen=True)
class WaterOptics:
    """Wideband coefficients of one water type for an RGB camera.

    Attributes:
        water_type: Jerlov type name.
        direct_transmission: (Z, 3) T_c(z) at `RANGE_TABLE_M`.
        forward_transmission: (Z, 3) share of the signal that arrives forward-scattered (blurred).
        backscatter_fraction: (Z, 3) F_c(z) at `RANGE_TABLE_M`.
        backscatter_inf: (3,) B-infinity per channel per unit surface irradiance at the camera depth.
        kd_per_m: (3,) wideband diffuse attenuation per channel (sunlight with depth).
        beam_attenuation_per_m: (3,) wideband c per channel (for forward scatter and lamps).
        scattering_per_m: (3,) wideband b per channel.
    """

    water_type: str
    direct_transmission: NDArray[np.float64]
    forward_transmission: NDArray[np.float64]
    backscatter_fraction: NDArray[np.float64]
    backscatter_inf: NDArray[np.float64]
    kd_per_m: NDArray[np.float64]
    beam_attenuation_per_m: NDArray[np.float64]
    scattering_per_m: NDArray[np.float64]

    def transmission(self, range_m: NDArray) -> NDArray[np.float32]:
        """(..., 3) direct-signal transmission T_c(range); range in metres (inf gives 0)."""
        return self._lookup(self.direct_transmission, range_m)

    def forward(self, range_m: NDArray) -> NDArray[np.float32]:
        """(..., 3) forward-scattered share of the signal at `range_m`."""
        return self._lookup(self.forward_transmission, range_m)

    def backscatter(self, range_m: NDArray) -> NDArray[np.float32]:
        """(..., 3) backscatter fraction F_c(range) of B-infinity; inf gives 1."""
        return self._lookup(self.backscatter_fraction, range_m)

    @staticmethod
    def _lookup(table: NDArray[np.float64], range_m: NDArray) -> NDArray[np.float32]:
        r = np.clip(
            np.nan_to_num(np.asarray(range_m, dtype=np.float32), posinf=RANGE_TABLE_M[-1]), 0, RANGE_TABLE_M[-1]
        )
        pos = r * np.float32((len(RANGE_TABLE_M) - 1) / RANGE_TABLE_M[-1])
        i = np.minimum(pos.astype(np.int32), len(RANGE_TABLE_M) - 2)
        f = (pos - i)[..., None]
        t = table.astype(np.float32)
        return t[i] * (1 - f) + t[i + 1] * f


def _spectrum(func, wavelengths: NDArray) -> NDArray[np.float64]:
    values = np.array([float(func(w)) for w in wavelengths])
    ok = np.isfinite(values)
    if not ok.any():
        raise ValueError("water spectrum has no finite values")
    # Some published rows are missing (Solonenko & Mobley's duplicated 5C rows): interpolate over them.
    return np.interp(wavelengths, wavelengths[ok], values[ok])


@lru_cache(maxsize=32)
def water_optics(water_type: str) -> WaterOptics:
    """Coefficients of a Jerlov water type (I, IA, IB, II, III, 1C, 3C, 5C, 7C, 9C).

    Raises:
        ValueError: for an unknown water type, listing the known ones.
    """
    if water_type not in JERLOV_TYPES:
        raise ValueError(f"water type {water_type!r} unknown; Jerlov types: {', '.join(JERLOV_TYPES)}")
    import jerlov  # the published tables; imported lazily so that importing the simulator stays cheap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # jerlov flags suspect table entries; its caveats are cited above
        water = jerlov.water(water_type, source="solonenko2015")
        a = _spectrum(water.a, WAVELENGTHS_NM)
        b = _spectrum(water.b, WAVELENGTHS_NM)
        kd = _spectrum(water.kd, WAVELENGTHS_NM)
    c = a + b
    bb = BACKSCATTER_RATIO * b
    response = np.exp(-0.5 * ((WAVELENGTHS_NM[:, None] - np.asarray(CHANNEL_CENTRES_NM)) / CHANNEL_SD_NM) ** 2)
    response /= response.sum(axis=0)
    z = RANGE_TABLE_M[:, None]
    atten = np.exp(-c[None, :] * z)  # (Z, L)
    direct = atten @ response  # flat reflectance and white light: the ratio to z = 0 is the transmission
    forward = np.exp(-(a + 0.5 * b)[None, :] * z) @ response - direct
    b_inf_spec = PATH_RADIANCE_GAIN * bb / (a + bb) / np.pi
    b_inf = b_inf_spec @ response
    back = ((1.0 - atten) * b_inf_spec[None, :]) @ response / b_inf
    return WaterOptics(
        water_type=water_type,
        direct_transmission=direct,
        forward_transmission=forward,
        backscatter_fraction=back,
        backscatter_inf=b_inf,
        kd_per_m=kd @ response,
        beam_attenuation_per_m=c @ response,
        scattering_per_m=b @ response,
    )
