"""The degradations of training images (blur and noise, up to the strengths of the degradation experiment)
and the target smoothing they earn, shared by the full-resolution and the pooled augmentation."""

from __future__ import annotations

import numpy as np

__all__ = [
    "BLUR_KERNELS_PX",
    "BLUR_KERNEL_SHARES",
    "MAX_NOISE_SIGMA",
    "degradation_smoothing",
    "draw_degradation",
]

BLUR_KERNELS_PX = (3, 5, 9, 15, 21)
BLUR_KERNEL_SHARES = (0.3, 0.25, 0.2, 0.15, 0.1)
MAX_NOISE_SIGMA = 0.3
# Target smoothing at the strongest blur and noise: the label of a badly degraded pixel is uncertain, and
# saying so in the targets is what makes the range variance rise with degradation (trained with the labels
# unchanged, the network learned to be blur-invariant instead: the variance stayed flat over the blur sweep).
MAX_BLUR_SMOOTHING = 0.6
MAX_NOISE_SMOOTHING = 0.6


def degradation_smoothing(blur_kernel_px: int, noise_sigma: float) -> float:
    """Target smoothing eps for an image blurred with a box kernel and with Gaussian noise of this sigma.

    Grows linearly from 0 (kernel 1, sigma 0) to MAX_BLUR_SMOOTHING at 21 px and MAX_NOISE_SMOOTHING at
    sigma 0.3; the two combine as independent corruptions: 1 - (1 - eps_blur)(1 - eps_noise). (A square-root
    blur ramp, more smoothing for 3- and 5-pixel kernels, was tried and left the blur sweep as it was.)
    """
    eps_blur = MAX_BLUR_SMOOTHING * min(max(blur_kernel_px - 1, 0) / (BLUR_KERNELS_PX[-1] - 1), 1.0)
    eps_noise = MAX_NOISE_SMOOTHING * min(max(noise_sigma, 0.0) / MAX_NOISE_SIGMA, 1.0)
    return 1.0 - (1.0 - eps_blur) * (1.0 - eps_noise)


def draw_degradation(rng: np.random.Generator) -> tuple[int, float]:
    """(box blur kernel in pixels, Gaussian noise sigma) of one training image: a blur for 35 % of the images
    (kernels 3 to 21 px, mostly mild), noise for half of them (sigma = 0.3 u², u uniform); 1 and 0.0 for none.

    Raises:
        nothing: every draw is valid.
    """
    size, sigma = 1, 0.0
    if rng.random() < 0.35:
        size = int(rng.choice(BLUR_KERNELS_PX, p=BLUR_KERNEL_SHARES))
    if rng.random() < 0.5:
        sigma = MAX_NOISE_SIGMA * rng.random() ** 2
    return size, sigma
