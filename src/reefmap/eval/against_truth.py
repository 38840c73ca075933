"""One fused map scored against a true terrain: the truth carried onto the map's cells, then the scores of
docs/architecture.md §8 (every caller, `reefmap map`, `reefmap evaluate map`, the experiments, scores so)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from reefmap.eval.map_scores import experiment_scores
from reefmap.eval.truth import TruthGrid, anchor_world_from_map, truth_on_grid
from reefmap.geometry.transform import Transform
from reefmap.mapping.grid import GridMap

__all__ = ["TrueTerrain", "score_against_truth"]


@dataclass(frozen=True)
class TrueTerrain:
    """A true heightfield in the world frame.

    Attributes:
        heights_m: (rows, cols) heights, metres.
        resolution_m: cell size, metres.
        origin_m: (2,) world (x, y) of cell (0, 0), metres.
        seen: (rows, cols) bool, cells the camera could see; None: all.
    """

    heights_m: NDArray[np.float64]
    resolution_m: float
    origin_m: NDArray[np.float64]
    seen: NDArray[np.bool_] | None = None


def score_against_truth(
    fused: GridMap,
    terrain: TrueTerrain,
    true_initial: Transform,
    estimated_initial: Transform,
    transect_x_range_m: tuple[float, float],
) -> tuple[dict[str, object], TruthGrid]:
    """The map's scores against the truth, and the truth on its cells.

    The truth is anchored at the first pose the map was built from (`anchor_world_from_map` of its true and
    its estimated value).

    Args:
        fused: the fused map (layers elevation, lower_bound, upper_bound).
        terrain: the true terrain.
        true_initial: world_from_base of the first frame (the truth).
        estimated_initial: map_from_base of the first frame as the map was given it.
        transect_x_range_m: (x_start, x_end) of the flown transect in the map frame, metres.

    Returns:
        (the `experiment_scores` dict, the truth on the map's cells).

    Raises:
        ValueError: a truth heightfield that is not 2-D, or a map without the fused layers.
    """
    world_from_map = anchor_world_from_map(true_initial, estimated_initial)
    truth = truth_on_grid(
        fused, terrain.heights_m, terrain.resolution_m, terrain.origin_m, terrain.seen, world_from_map
    )
    x, y = fused.cell_positions()
    scores = experiment_scores(
        fused["elevation"],
        fused["lower_bound"],
        fused["upper_bound"],
        truth.height_m,
        truth.visible,
        y,
        fused.resolution_m,
        x_m=x,
        transect_x_range_m=transect_x_range_m,
    )
    return scores, truth
