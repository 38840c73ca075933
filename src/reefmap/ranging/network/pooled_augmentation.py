"""Photometric augmentation of frames already average-pooled by the network's input stride.

A network with `input_stride` s average-pools its input by s first, so in training it sees only the pooled
frames. Gamma, colour cast, blur and noise applied to the full-resolution frame and then pooled cost s² times
the work of applying them to the pooled frame; at s = 4 the full-resolution path took about 0.18 s of a 0.41 s
whole-frame training step. This module applies the same augmentation to the pooled frames, treating each
pooled pixel as a block of s x s equal pixels:

- colour cast (a per-channel factor) and mirroring commute with pooling exactly;
- gamma is applied to the block mean (the block's mean of x^gamma differs from it only where a block has
  strong detail: Jensen's gap);
- a k-pixel box blur followed by the pooling is, for block-constant images, one discrete kernel on the pooled
  grid (`pooled_box_kernel`), exact;
- Gaussian noise of sigma added per pixel and clipped to [0, 1] averages, over a block of s² equal pixels, to
  the clipped normal's mean plus a normal deviation of its standard deviation / s (`clipped_noise_moments`):
  the clipping bias of dark and bright pixels is kept, which a plain sigma / s would drop.

The random draws per frame are those of the full-resolution augmentation (`reefmap.ranging.network.train._augment`),
in the same order, and so is the target smoothing (`reefmap.ranging.network.degradation`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import convolve1d, uniform_filter1d
from scipy.special import ndtr

from reefmap.ranging.network.degradation import (
    ToneRanges,
    degradation_smoothing,
    draw_degradation,
    draw_tone,
    noise_generator,
    standard_normal,
)
from reefmap.ranging.white_balance import balance_gains

__all__ = ["augment_pooled", "clipped_noise_moments", "pooled_box_kernel"]

_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


def pooled_box_kernel(size_px: int, stride: int) -> np.ndarray:
    """1-D kernel on the pooled grid equal to a centred box blur of `size_px` full-resolution pixels followed
    by mean pooling by `stride`, for signals constant within each pooled block; symmetric, sums to 1.

    Raises:
        ValueError: an even or non-positive size, or a stride below 1.
    """
    if size_px < 1 or size_px % 2 == 0 or stride < 1:
        raise ValueError(f"pooled_box_kernel: size_px must be odd and positive, stride >= 1 (got {size_px}, {stride})")
    reach = -(-(size_px // 2) // stride) + 1  # pooled blocks the box can reach on each side, and one spare
    impulse = np.zeros(stride * (2 * reach + 1))
    impulse[stride * reach : stride * (reach + 1)] = 1.0  # one block of ones
    blurred = uniform_filter1d(impulse, size_px, mode="constant")
    kernel = blurred.reshape(2 * reach + 1, stride).mean(axis=1)
    return kernel


def clipped_noise_moments(mean: np.ndarray, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of clip(m + sigma Z, 0, 1), Z standard normal, for each value m of `mean` (any shape).

    With a = -m / sigma, b = (1 - m) / sigma, Phi and phi the normal CDF and density:
    E = m (Phi(b) - Phi(a)) + sigma (phi(a) - phi(b)) + 1 - Phi(b) and
    E[Y^2] = m^2 (Phi(b) - Phi(a)) + 2 m sigma (phi(a) - phi(b)) + sigma^2 (Phi(b) - Phi(a) + a phi(a) - b phi(b))
    + 1 - Phi(b) (the moments of a normal truncated to [a, b], plus the mass clipped onto 1).

    Raises:
        ValueError: sigma <= 0.
    """
    if not sigma > 0:
        raise ValueError(f"clipped_noise_moments: sigma must be > 0, got {sigma}")
    m = np.asarray(mean)
    a = -m / sigma
    b = (1.0 - m) / sigma
    cdf_a, cdf_b = ndtr(a), ndtr(b)
    pdf_a = _INV_SQRT_2PI * np.exp(-0.5 * a * a)
    pdf_b = _INV_SQRT_2PI * np.exp(-0.5 * b * b)
    inside = cdf_b - cdf_a
    above = 1.0 - cdf_b
    first = m * inside + sigma * (pdf_a - pdf_b) + above
    second = m * m * inside + 2.0 * m * sigma * (pdf_a - pdf_b) + sigma**2 * (inside + a * pdf_a - b * pdf_b) + above
    return first, np.maximum(second - first * first, 0.0)


def augment_pooled(
    pooled: np.ndarray, rng: np.random.Generator, stride: int, tone: ToneRanges | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Gamma, colour cast, blur and noise of pooled frames (N, h, w, 3) float32 in [0, 1], as if applied to
    the full-resolution frames before their pooling by `stride` (module docstring).

    Args:
        pooled: the frames' block means.
        rng: the run's random stream (drawn from as by the full-resolution augmentation).
        stride: the pooling factor the frames were made with.
        tone: the ranges of gamma, cast and white balance (default `ToneRanges()`).

    Returns:
        The augmented frames in [0, 1], (N, h, w, 3) float32, and each one's target smoothing (N,) float32.

    Raises:
        ValueError: frames not (N, h, w, 3), or a stride below 1.
    """
    if pooled.ndim != 4 or pooled.shape[3] != 3 or stride < 1:
        raise ValueError(f"augment_pooled: frames must be (N, h, w, 3) and stride >= 1, got {pooled.shape}, {stride}")
    out = np.empty(pooled.shape, dtype=np.float32)
    smoothing = np.zeros(len(pooled), dtype=np.float32)
    noise = noise_generator(rng)
    for k, image in enumerate(pooled):
        gamma, cast, balance = draw_tone(rng, tone)
        if balance:  # the block means' channel means are the frame's
            cast = cast * balance_gains(image.reshape(-1, 3).mean(axis=0)).astype(np.float32)
        x = image ** np.float32(gamma) * cast
        size, sigma = draw_degradation(rng)
        if size > 1:
            kernel = pooled_box_kernel(size, stride)
            x = convolve1d(convolve1d(x, kernel, axis=0, mode="nearest"), kernel, axis=1, mode="nearest")
        if sigma > 0:
            mean, var = clipped_noise_moments(x, sigma)
            x = mean + np.sqrt(var) / stride * standard_normal(x.shape, noise)
        np.clip(x, 0.0, 1.0, out=out[k])
        smoothing[k] = degradation_smoothing(size, sigma)
    return out, smoothing
