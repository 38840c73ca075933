"""Decoding image files and compressed image messages with a bound on their size: a small file that expands
to a huge image (a decompression bomb) is a bad frame, not the end of the run."""

from __future__ import annotations

import os
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

__all__ = ["MAX_IMAGE_PIXELS", "decode_image_file"]

MAX_IMAGE_PIXELS = 50_000_000
"""Largest image reefmap decodes, pixels (a 50-megapixel frame; the network takes 0.2 megapixels)."""


def decode_image_file(source: str | os.PathLike | BinaryIO, name: str, rgb: bool) -> NDArray[np.uint8]:
    """The pixels of a PNG / JPEG file or buffer: (H, W, 3) uint8 RGB with `rgb` (grey replicated), else as
    stored ((H, W) or (H, W, C)).

    Raises:
        ValueError: naming `name`, for a missing, truncated, corrupt or undecodable image, or one of more than
            `MAX_IMAGE_PIXELS` pixels (checked from its header, before any pixel is decoded).
    """
    try:
        with Image.open(source) as image:
            width, height = image.size
            if width * height > MAX_IMAGE_PIXELS:
                raise ValueError(
                    f"{name}: image too large, {width}x{height} pixels (reefmap decodes up to {MAX_IMAGE_PIXELS:,})"
                )
            image.load()
            return np.asarray(image.convert("RGB") if rgb else image).copy()
    except FileNotFoundError as exc:
        raise ValueError(f"{name}: image not found") from exc
    except Image.DecompressionBombError as exc:
        raise ValueError(f"{name}: image too large ({exc})") from exc
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise ValueError(f"{name}: corrupt image ({exc})") from exc
