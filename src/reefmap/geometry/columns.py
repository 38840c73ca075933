"""Cross and dot products of many 3-vectors stored as (3, N) columns.

At a few hundred to a few thousand vectors, `np.cross` and `np.einsum` on (N, 3) rows spend most of their time
in argument handling; three multiplies and adds per component on contiguous columns cost several times less.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["cross_columns", "dot_columns"]


def cross_columns(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """(3, N) cross products of (3, N) columns a and b (either may be (3, 1), broadcast)."""
    return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def dot_columns(a: NDArray, b: NDArray) -> NDArray[np.float64]:
    """(N,) dot products of (3, N) columns a and b (either may be (3, 1), broadcast)."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
