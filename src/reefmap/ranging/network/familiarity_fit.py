"""Fitting a network's familiarity (`reefmap.ranging.network.familiarity`) on simulated frames: the reference
statistics on frames of the training distribution, the onset on held-out frames of it, the rate on those frames
and on frames pushed off it (wide colour casts and grey-world balance of the held-out frames, and frames of other
lenses and camera poses with and without the casts). Needs PyTorch.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray
from scipy.special import softmax

from reefmap.ranging.measured import IGNORE_LABEL
from reefmap.ranging.metrics import calibration as calibration_scores
from reefmap.ranging.network.calibration import LogitCalibration
from reefmap.ranging.network.degradation import ToneRanges, draw_tone
from reefmap.ranging.network.familiarity import Familiarity, fit_rates, flattening, lens_distance, reference_statistics
from reefmap.ranging.network.inputs import normalise
from reefmap.ranging.network.model import RangeNet
from reefmap.ranging.white_balance import grey_world

__all__ = ["SHIFT_TONE", "fit_familiarity", "focal_px_of_fov", "frame_features", "toned"]

logger = logging.getLogger(__name__)

SHIFT_TONE = ToneRanges(gamma=(0.6, 1.6), cast=(0.35, 1.6))
"""The colour casts the off-distribution frames get: gamma 0.6-1.6 and each channel 0.35-1.6 times, water from
clear blue to green as cameras record it (docs/experiments.md, "colour randomisation")."""


# The fit's pixels: every 4th row and column, from the 2nd (neighbouring pixels say nearly the same).
_GRID_PX = 4


def frame_features(
    net: RangeNet, calibration: LogitCalibration, images: NDArray[np.uint8], *, batch: int = 8
) -> tuple[NDArray[np.float64], NDArray[np.float32]]:
    """(N, F) frame-mean features and (N, C, H / 4, W / 4) calibrated logits (without the familiarity's
    flattening) of uint8 frames (N, H, W, 3), on the fit's grid (`_grid`).

    Raises:
        ValueError: images not (N, H, W, 3) uint8.
    """
    import torch

    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"frame_features: expected (N, H, W, 3) uint8 frames, got {images.shape} {images.dtype}")
    net.eval()
    plain = replace(calibration, familiarity=None)
    features, logits = [], []
    with torch.no_grad():
        for start in range(0, len(images), batch):
            z, f = net.forward_with_features(torch.from_numpy(normalise(images[start : start + batch])))
            logits.append(plain.apply(_grid(z.numpy())).astype(np.float32))
            features.append(f.numpy().astype(np.float64))
    return np.concatenate(features), np.concatenate(logits)


def _grid(a: NDArray) -> NDArray:
    """The fit's grid of the last two axes."""
    offset = _GRID_PX // 2
    return a[..., offset::_GRID_PX, offset::_GRID_PX]


def toned(images: NDArray[np.uint8], rng: np.random.Generator, tone: ToneRanges = SHIFT_TONE) -> NDArray[np.uint8]:
    """Each frame with a gamma and colour cast drawn in `tone` ((u / 255)^gamma * cast, as training's
    augmentation), back to uint8."""
    out = np.empty_like(images)
    levels = np.arange(256, dtype=np.float64) / 255.0
    for k, image in enumerate(images):
        gamma, cast, _ = draw_tone(rng, tone)
        table = np.clip(levels[None, :] ** gamma * cast[:, None], 0.0, 1.0)
        out[k] = np.round(table[np.arange(3), image] * 255.0).astype(np.uint8)
    return out


def focal_px_of_fov(fov_deg: NDArray | float, width_px: int) -> NDArray[np.float64]:
    """Horizontal focal length (pixels) of a pinhole `width_px` wide with horizontal field of view `fov_deg`."""
    return 0.5 * width_px / np.tan(np.radians(np.asarray(fov_deg, dtype=np.float64)) / 2.0)


def fit_familiarity(
    net: RangeNet,
    calibration: LogitCalibration,
    reference: NDArray[np.uint8],
    held_out: tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float64]],
    wide: tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.float64]],
    training_fov_deg: float,
    *,
    onset_quantile: float = 1.0,
    shrinkage: float = 0.01,
    pixels_per_set: int = 200_000,
    seed: int = 0,
) -> tuple[Familiarity, dict]:
    """Fit the familiarity of `net` under `calibration`.

    Args:
        net: the network (flip-averaged as it is exported).
        calibration: its logit calibration (any familiarity in it is ignored).
        reference: (N, H, W, 3) frames of the training distribution (not its training frames).
        held_out: (images, labels, horizontal fields of view (N,) deg) other frames of the training
            distribution: the onset is the `onset_quantile` of their distances, and they and their cast and
            grey-world twins enter the rates.
        wide: (images, labels, fields of view) frames of other lenses and poses: they and their cast twins
            enter the rates.
        training_fov_deg: the training frames' horizontal field of view (f_train).
        onset_quantile: in (0, 1]; 1, the largest held-out distance, flattens no frame of the training
            distribution.
        shrinkage: of the reference covariance (`reference_statistics`).
        pixels_per_set: labelled pixels drawn from each of the five sets for the rate.
        seed: of the casts and the pixel draws.

    Returns:
        The familiarity and its record for the model card (the sets' frames, median distances, and NLL and
        ECE before and after).

    Raises:
        ValueError: empty sets, mismatched images and labels, or a quantile outside (0, 1].
    """
    if not 0 < onset_quantile <= 1:
        raise ValueError(f"fit_familiarity: onset_quantile must lie in (0, 1], got {onset_quantile}")
    for name, (images, labels, fov) in (("held_out", held_out), ("wide", wide)):
        if len(images) == 0 or images.shape[:3] != labels.shape or np.shape(fov) != (len(images),):
            raise ValueError(
                f"fit_familiarity: {name} needs frames with labels and fields of view, got {images.shape}, "
                f"{labels.shape}, {np.shape(fov)}"
            )
    rng = np.random.default_rng(seed)
    width_px = reference.shape[2]
    training_focal_px = float(focal_px_of_fov(training_fov_deg, width_px))
    mean, whitening = reference_statistics(frame_features(net, calibration, reference)[0], shrinkage)
    measure = Familiarity(mean, whitening, 0.0, 0.0)  # the distance alone, before the onset and rates exist
    held_lens, wide_lens = (lens_distance(focal_px_of_fov(s[2], width_px), training_focal_px) for s in (held_out, wide))
    sets = {
        "held_out": (held_out[0], held_out[1], held_lens),
        "held_out_cast": (toned(held_out[0], rng), held_out[1], held_lens),
        "held_out_grey_world": (np.stack([grey_world(a) for a in held_out[0]]), held_out[1], held_lens),
        "wide": (wide[0], wide[1], wide_lens),
        "wide_cast": (toned(wide[0], rng), wide[1], wide_lens),
    }
    sampled = {name: _pixels(net, calibration, *arrays, measure) for name, arrays in sets.items()}
    onset = float(np.quantile(sampled["held_out"][4], onset_quantile))
    drawn = [_draw(s, pixels_per_set, rng) for s in sampled.values()]
    rate, lens_rate = fit_rates(*(np.concatenate([d[i] for d in drawn]) for i in range(4)), onset)
    familiarity = Familiarity(mean, whitening, onset, rate, training_focal_px, lens_rate)
    record = {
        "onset": onset,
        "rate": rate,
        "training_focal_px": training_focal_px,
        "lens_rate": lens_rate,
        "onset_quantile": onset_quantile,
        "shrinkage": shrinkage,
        "features": len(mean),
        "reference_frames": len(reference),
        "sets": {name: _scores(s, familiarity) for name, s in sampled.items()},
    }
    logger.info("familiarity: onset %.2f, rate %.4f", onset, rate)
    return familiarity, record


def _pixels(net, calibration, images, labels, lens, measure: Familiarity):
    """(logits (M, C), labels (M,), each pixel's image distance (M,) and lens distance (M,), the frames'
    distances (N,)) of the labelled pixels on the fit's grid."""
    features, logits = frame_features(net, calibration, images)
    distance = measure.distance(features)
    grid = _grid(labels)
    keep = grid != IGNORE_LABEL
    per_pixel = [np.broadcast_to(np.asarray(a)[:, None, None], grid.shape)[keep] for a in (distance, lens)]
    return np.moveaxis(logits, 1, -1)[keep], grid[keep].astype(np.int64), *per_pixel, distance


def _draw(sample, count, rng):
    chosen = rng.choice(len(sample[1]), size=min(count, len(sample[1])), replace=False)
    return tuple(a[chosen] for a in sample[:4])


def _scores(sample, familiarity: Familiarity) -> dict:
    logits, labels, distance, lens, frame_distance = sample
    g = flattening(distance, familiarity.onset, familiarity.rate, lens, familiarity.lens_rate)
    before = calibration_scores(softmax(logits, axis=1), labels)
    after = calibration_scores(softmax(logits * g[:, None], axis=1), labels)
    return {
        "frames": len(frame_distance),
        "median_distance": float(np.median(frame_distance)),
        "pixel_accuracy": float(np.mean(logits.argmax(axis=1) == labels)),
        "nll_before": before["nll"],
        "nll_after": after["nll"],
        "ece_before": before["ece"],
        "ece_after": after["ece"],
    }
