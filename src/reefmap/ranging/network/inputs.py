"""The network's input normalisation, importable without PyTorch (shared by training, the exported ONNX
model's callers and the benchmarks): images in [0, 1], then (x - INPUT_MEAN) / INPUT_STD, channels first."""

from __future__ import annotations

import numpy as np

__all__ = ["INPUT_MEAN", "INPUT_STD", "float_images_to_input", "normalise"]

INPUT_MEAN = 0.5
INPUT_STD = 0.25


def normalise(images_u8: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32 network input: [0, 1], then (x - 0.5) / 0.25."""
    return float_images_to_input(images_u8.astype(np.float32) / 255.0)


def float_images_to_input(images: np.ndarray) -> np.ndarray:
    """(N, H, W, 3) float in [0, 1] -> (N, 3, H, W) float32 network input."""
    return np.ascontiguousarray(((images - INPUT_MEAN) / INPUT_STD).transpose(0, 3, 1, 2), dtype=np.float32)
