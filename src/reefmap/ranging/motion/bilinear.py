"""A bilinear sample of an image, for the compiled matching kernels."""

from __future__ import annotations

import math

import numba

__all__ = ["bilinear"]


@numba.njit(cache=True, error_model="numpy")
def bilinear(image, u, v):  # pragma: no cover - compiled
    """The (h, w) image's bilinear value at column u, row v (pixels of that image, inside [0, w - 1] x
    [0, h - 1]: the callers keep their windows inside, and the last row and column reach the far edge)."""
    h, w = image.shape
    u0 = min(int(math.floor(u)), w - 2)
    v0 = min(int(math.floor(v)), h - 2)
    fu = u - u0
    fv = v - v0
    top = image[v0, u0] + fu * (image[v0, u0 + 1] - image[v0, u0])
    bottom = image[v0 + 1, u0] + fu * (image[v0 + 1, u0 + 1] - image[v0 + 1, u0])
    return top + fv * (bottom - top)
