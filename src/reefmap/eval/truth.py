"""Ground truth on the map's grid: the true terrain expressed in the map frame anchored at the initial pose.

The map lives in the frame of the pose estimates it was built with. At the first frame the estimate and the
truth agree up to that frame's choice of origin, so the truth is carried into the map frame by
world_from_map = true_0 * estimated_0^-1 (the paper shifts its ground truth "to the initial robot-centric
pose" the same way). Heightfields stay heightfields only under a rotation about the vertical, so the anchor
may hold a yaw but no roll or pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates

from reefmap.geometry.rotations import matrix_from_ypr
from reefmap.geometry.transform import Transform
from reefmap.mapping.grid import GridMap

__all__ = ["TruthGrid", "anchor_world_from_map", "truth_on_grid"]


@dataclass(frozen=True)
class TruthGrid:
    """True heights on a map's cells.

    Attributes:
        height_m: (rows, cols) true height at each cell centre, map frame; NaN outside the truth terrain.
        visible: (rows, cols) bool, cells the camera could see (a ray hit them within the coverage range).
    """

    height_m: NDArray[np.float64]
    visible: NDArray[np.bool_]


def anchor_world_from_map(true_initial: Transform, estimated_initial: Transform) -> Transform:
    """world_from_map = true_0 * estimated_0^-1, kept to its translation and yaw.

    Both frames are gravity-aligned (roll and pitch come from the vehicle's inclinometer), so an estimate's
    roll or pitch error at the first frame is an error of that frame, not a tilt of the map.
    """
    full = true_initial @ estimated_initial.inverse()
    yaw = math.atan2(full.rotation[1, 0], full.rotation[0, 0])
    return Transform(matrix_from_ypr(yaw, 0.0, 0.0), full.translation_m)


def truth_on_grid(
    grid: GridMap,
    heights_m: NDArray,
    resolution_m: float,
    origin_m: NDArray,
    seen: NDArray | None = None,
    world_from_map: Transform | None = None,
) -> TruthGrid:
    """Sample a truth heightfield at the centres of a map's cells (buffer order, like `grid[layer]`).

    Args:
        grid: the map (its geometry only).
        heights_m: (nx, ny) truth vertex heights, world frame (i along x, j along y), metres.
        resolution_m: vertex spacing, metres.
        origin_m: (2,) world position of vertex (0, 0), metres.
        seen: (nx, ny) bool vertices the camera saw; None: every vertex.
        world_from_map: the anchor (`anchor_world_from_map`); None: the map frame is the world frame.

    Returns:
        `TruthGrid` in the map frame.

    Raises:
        ValueError: shapes that disagree, non-positive resolution, or an anchor with roll or pitch.
    """
    heights = np.asarray(heights_m, dtype=np.float64)
    if heights.ndim != 2 or min(heights.shape) < 2:
        raise ValueError(f"heights_m: expected an (nx, ny) grid of at least 2x2, got shape {heights.shape}")
    if not resolution_m > 0:
        raise ValueError(f"resolution_m: must be positive, got {resolution_m}")
    if seen is not None and np.shape(seen) != heights.shape:
        raise ValueError(f"seen: shape {np.shape(seen)} differs from heights_m {heights.shape}")
    anchor = world_from_map or Transform(np.eye(3), np.zeros(3))
    if abs(anchor.rotation[2, 2] - 1.0) > 1e-9:
        raise ValueError("world_from_map: the anchor has roll or pitch; heights cannot be carried over")
    x, y = grid.cell_positions()
    cells_map = np.stack([x, y, np.zeros_like(x)], axis=-1).reshape(-1, 3)
    cells_world = anchor.apply(cells_map)
    origin = np.asarray(origin_m, dtype=np.float64)
    fi = (cells_world[:, 0] - origin[0]) / resolution_m
    fj = (cells_world[:, 1] - origin[1]) / resolution_m
    inside = (fi >= 0) & (fi <= heights.shape[0] - 1) & (fj >= 0) & (fj <= heights.shape[1] - 1)
    h = map_coordinates(heights, [fi, fj], order=1, mode="nearest")
    # A map height z_map is z_world - t_z (rotation about the vertical only).
    h = np.where(inside, h - anchor.translation_m[2], np.nan).reshape(x.shape)
    if seen is None:
        visible = inside.reshape(x.shape)
    else:
        ii = np.clip(np.rint(fi).astype(np.int64), 0, heights.shape[0] - 1)
        jj = np.clip(np.rint(fj).astype(np.int64), 0, heights.shape[1] - 1)
        visible = (np.asarray(seen, dtype=bool)[ii, jj] & inside).reshape(x.shape)
    return TruthGrid(h, visible)
