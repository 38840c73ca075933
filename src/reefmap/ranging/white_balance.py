"""Grey-world white balance: the colour of the water taken out of an image by scaling each channel to the
image's mean grey (Buchsbaum 1980). A range estimator that reads range from the geometry and not from the
water's colour scores an image and its white-balanced twin alike."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["balance_gains", "grey_world"]


def balance_gains(channel_means: ArrayLike, max_gain: float = 8.0) -> NDArray[np.float64]:
    """(3,) grey-world gains: each channel scaled to the mean of the three channel means, at most
    `max_gain` (a channel with almost no light is not blown up to noise).

    Raises:
        nothing: a dark channel gets `max_gain`.
    """
    m = np.asarray(channel_means, dtype=np.float64)
    return np.minimum(m.mean() / np.maximum(m, 1e-6), max_gain)


def grey_world(image: NDArray[np.uint8], max_gain: float = 8.0) -> NDArray[np.uint8]:
    """(H, W, 3) uint8: each channel scaled by its `balance_gains`, so that its mean is the mean over the
    channels, clipped to 255.

    Args:
        image: (H, W, 3) uint8 RGB.
        max_gain: the largest gain a channel gets.

    Raises:
        ValueError: an image that is not (H, W, 3) uint8 or a gain below 1.
    """
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"grey_world: expected an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
    if not max_gain >= 1.0:
        raise ValueError(f"grey_world: max_gain must be >= 1, got {max_gain}")
    x = a.astype(np.float64)
    gains = balance_gains(x.reshape(-1, 3).mean(axis=0), max_gain)
    return np.clip(x * gains + 0.5, 0, 255).astype(np.uint8)
