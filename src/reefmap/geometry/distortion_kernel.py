"""The plumb_bob lens distortion for compiled kernels (`PinholeCamera.distort_normalized` is the NumPy form)."""

from __future__ import annotations

import numba

__all__ = ["distort"]


@numba.njit(cache=True, inline="always", error_model="numpy")
def distort(xn, yn, distortion):  # pragma: no cover - compiled
    """Distorted normalised coordinates (xd, yd) of undistorted ones (xn, yn); distortion = (k1, k2, p1, p2, k3)."""
    k1, k2, p1, p2, k3 = distortion[0], distortion[1], distortion[2], distortion[3], distortion[4]
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
    return xd, yd
