"""A strong blue-green cast of real water on a rendered frame: the "wrong network" test of the range posterior.

The simulator's water (`reefmap.sim.water`, Jerlov types) attenuates each channel along the path, and the
training images vary their colour by at most 10 % per channel (`reefmap.ranging.network.degradation`). Real
coastal water, and a camera white-balanced for air, give a far stronger cast than that: red is mostly gone,
and a green-blue veil of scattered light lifts the dark parts of the image (Akkaynak and Treibitz, "Sea-thru",
CVPR 2019, model the image as direct signal times per-channel transmission plus per-channel backscatter).
`blue_green_cast` applies that model with fixed transmissions and backscatter: an image the range network
was never trained on, but whose texture the plane sweep still matches (the NCC ignores gain and offset).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["BACKSCATTER", "TRANSMISSION", "blue_green_cast"]

TRANSMISSION = np.array([0.30, 0.80, 0.90])
"""Per-channel (R, G, B) share of the signal that reaches the camera."""
BACKSCATTER = np.array([0.02, 0.16, 0.20])
"""Per-channel (R, G, B) veil of scattered light, on the [0, 1] scale of the image."""


def blue_green_cast(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W, 3) uint8 image times `TRANSMISSION` plus `BACKSCATTER` per channel, rounded and clipped.

    Raises:
        ValueError: not an (H, W, 3) uint8 image.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"image: expected (H, W, 3) uint8, got shape {img.shape} dtype {img.dtype}")
    cast = img * TRANSMISSION + 255.0 * BACKSCATTER
    return np.clip(np.rint(cast), 0, 255).astype(np.uint8)
