"""Images of any size fitted to the range model's input: the largest centred window of the model's aspect,
resized to the model's size, with the camera cropped and scaled to match. `reefmap map` and
`reefmap evaluate real` fit their frames with the same code."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from PIL import Image

from reefmap.geometry.camera import PinholeCamera

__all__ = ["Window", "camera_for_model", "fit_image", "fit_nearest", "model_window"]

ASPECT_TOLERANCE = 0.01
"""Relative aspect difference up to which the whole image is resized (as `PinholeCamera.scaled` accepts)."""

Window = tuple[int, int, int, int]
"""(x0, y0, width, height) of a window of an image, pixels."""


def model_window(width_px: int, height_px: int, size_px: tuple[int, int]) -> Window:
    """The largest centred window of a width_px x height_px image with the aspect of the model's
    (width, height) `size_px`; the whole image where the aspects agree within 1 %.

    Raises:
        ValueError: a non-positive size.
    """
    mw, mh = (int(v) for v in size_px)
    if min(width_px, height_px, mw, mh) <= 0:
        raise ValueError(f"model_window: sizes must be positive, got {width_px}x{height_px} and {mw}x{mh}")
    aspect = mw / mh
    if abs((width_px / height_px) / aspect - 1.0) <= ASPECT_TOLERANCE:
        return 0, 0, int(width_px), int(height_px)
    if width_px / height_px > aspect:
        w = int(round(height_px * aspect))
        return (width_px - w) // 2, 0, w, int(height_px)
    h = int(round(width_px / aspect))
    return 0, (height_px - h) // 2, int(width_px), h


def camera_for_model(camera: PinholeCamera, size_px: tuple[int, int]) -> PinholeCamera:
    """The camera of the images `fit_image` makes of this camera's images: cropped to `model_window`, then
    scaled to the model's (width, height); `camera` itself where its size is the model's."""
    if (camera.width_px, camera.height_px) == tuple(size_px):
        return camera
    window = model_window(camera.width_px, camera.height_px, size_px)
    cropped = camera if window == (0, 0, camera.width_px, camera.height_px) else camera.cropped(*window)
    return cropped.scaled(*size_px)


def fit_image(image: NDArray[np.uint8], size_px: tuple[int, int]) -> NDArray[np.uint8]:
    """(h, w, 3) uint8 at the model's (width, height) `size_px`: the `model_window` of `image`, resized
    bilinearly.

    Raises:
        ValueError: an image that is not (H, W, 3) uint8.
    """
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[2] != 3 or a.dtype != np.uint8:
        raise ValueError(f"fit_image: expected an (H, W, 3) uint8 image, got {a.shape} {a.dtype}")
    cropped = _crop(a, size_px)
    if cropped.shape[1::-1] == tuple(size_px):
        return cropped
    return np.asarray(Image.fromarray(cropped).resize(tuple(size_px), Image.BILINEAR))


def fit_nearest(values: NDArray, size_px: tuple[int, int]) -> NDArray:
    """(h, w) per-pixel values (depth, labels) fitted as `fit_image` fits the image they belong to, each
    output pixel taking the input pixel nearest its centre: no value is blended with a neighbour or a hole.

    Raises:
        ValueError: values that are not (H, W).
    """
    a = np.asarray(values)
    if a.ndim != 2:
        raise ValueError(f"fit_nearest: expected (H, W) values, got {a.shape}")
    cropped = _crop(a, size_px)
    h, w = cropped.shape
    mw, mh = (int(v) for v in size_px)
    rows = np.minimum(((np.arange(mh) + 0.5) * h / mh).astype(np.int64), h - 1)
    cols = np.minimum(((np.arange(mw) + 0.5) * w / mw).astype(np.int64), w - 1)
    return cropped[rows[:, None], cols[None, :]]


def _crop(a: NDArray, size_px: tuple[int, int]) -> NDArray:
    x0, y0, w, h = model_window(a.shape[1], a.shape[0], size_px)
    return a[y0 : y0 + h, x0 : x0 + w]
