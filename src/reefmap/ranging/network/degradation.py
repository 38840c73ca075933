"""The random draws of the training augmentation — tone (gamma, colour cast) and degradations (blur and noise,
up to the strengths of the degradation experiment) — and the target smoothing the degradations earn, shared
by the full-resolution and the pooled augmentation so that both draw the same in the same order."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

__all__ = [
    "BLUR_KERNELS_PX",
    "BLUR_KERNEL_SHARES",
    "MAX_NOISE_SIGMA",
    "ToneRanges",
    "degradation_smoothing",
    "draw_degradation",
    "draw_tone",
    "noise_generator",
    "standard_normal",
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


@dataclass(frozen=True)
class ToneRanges:
    """How far the training augmentation moves an image's tone."""

    gamma: tuple[float, float] = (0.8, 1.25)
    """Range of the gamma exponent, drawn uniformly."""
    cast: tuple[float, float] = (0.9, 1.1)
    """Range of each channel's factor, drawn uniformly per channel: a colour cast (the water's colour)."""
    white_balance_share: float = 0.0
    """Share of the images white-balanced (grey world, `reefmap.ranging.white_balance.balance_gains`) before
    the cast: the network also sees its frames without the water's colour."""

    def __post_init__(self) -> None:
        for name in ("gamma", "cast"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"tone.{name}: expected 0 < low <= high, got {getattr(self, name)}")
        if not 0.0 <= self.white_balance_share <= 1.0:
            raise ValueError(f"tone.white_balance_share must be in [0, 1], got {self.white_balance_share}")


def draw_tone(rng: np.random.Generator, tone: ToneRanges | None = None) -> tuple[float, np.ndarray, bool]:
    """(gamma, colour cast (3,) float32, whether to white-balance) of one training image, in `tone`'s ranges
    (default `ToneRanges()`: gamma in [0.8, 1.25], casts in [0.9, 1.1], never balanced). The balance is drawn
    only where its share is above 0, so the default draws the same stream as a tone without it.

    Raises:
        nothing: every draw is valid.
    """
    tone = tone or ToneRanges()
    gamma = rng.uniform(*tone.gamma)
    cast = rng.uniform(*tone.cast, 3).astype(np.float32)
    balance = bool(tone.white_balance_share > 0 and rng.random() < tone.white_balance_share)
    return gamma, cast, balance


def noise_generator(rng: np.random.Generator) -> torch.Generator:
    """A torch generator for a batch's Gaussian noise, seeded from `rng` (a run stays reproducible): numpy's
    normal draws cost ~9 ms per 512x384 frame, torch's ~1.7 ms (a whole-frame training step 0.445 -> 0.399 s).

    Raises:
        nothing.
    """
    return torch.Generator().manual_seed(int(rng.integers(2**62)))


def standard_normal(shape: tuple[int, ...], generator: torch.Generator) -> np.ndarray:
    """float32 standard normal draws of `shape` from a torch generator.

    Raises:
        RuntimeError: (torch) a negative size in `shape`.
    """
    return torch.randn(shape, generator=generator, dtype=torch.float32).numpy()
