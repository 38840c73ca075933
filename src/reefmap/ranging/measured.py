"""Class labels of a measured range image with holes (real frames: depth from photogrammetry or stereo)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import binary_dilation

from reefmap.ranging.bins import RangeBins, labels_from_range

__all__ = ["IGNORE_LABEL", "labels_with_holes"]

IGNORE_LABEL = 255
"""Label of a pixel without a usable measurement: left out of every score and loss."""


def labels_with_holes(range_m: ArrayLike, bins: RangeBins | None = None, margin_px: int = 2) -> NDArray[np.uint8]:
    """Class index of each measured range, IGNORE_LABEL at the holes and within `margin_px` of them.

    The margin drops the pixels at a hole's rim, where a reconstruction's depth is least reliable and a
    resized image mixes surface and hole.

    Args:
        range_m: (H, W) range along the ray, metres; NaN = no measurement (a hole). Measured free space is
            a finite range beyond the last bin edge.
        bins: the bin layout (default the paper's).
        margin_px: pixels dropped around each hole.

    Raises:
        ValueError: not 2-D, a negative range or a negative margin.
    """
    r = np.asarray(range_m, dtype=np.float64)
    if r.ndim != 2:
        raise ValueError(f"labels_with_holes: expected an (H, W) range image, got {r.shape}")
    if margin_px < 0:
        raise ValueError(f"labels_with_holes: margin_px must be >= 0, got {margin_px}")
    holes = ~np.isfinite(r)
    if margin_px and holes.any():
        holes = binary_dilation(holes, iterations=margin_px)
    labels = labels_from_range(np.where(np.isfinite(r), r, 0.0), bins)
    labels[holes] = IGNORE_LABEL
    return labels
