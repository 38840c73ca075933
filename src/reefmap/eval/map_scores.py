"""Map-versus-truth scores over the cells a map observed (DESIGN §8 keys, the subset defined so far)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MapScores", "score_map"]


@dataclass(frozen=True)
class MapScores:
    """Errors of a fused map against truth heights, metres; shares in [0, 1]."""

    observed_cells: int
    coverage: float
    rmse_m: float
    mae_m: float
    max_abs_error_m: float
    bounds_containment: float
    mean_bound_width_m: float

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict for metrics.json."""
        return asdict(self)


def score_map(
    elevation_m: NDArray[np.float64],
    lower_m: NDArray[np.float64],
    upper_m: NDArray[np.float64],
    truth_m: NDArray[np.float64],
    visible: NDArray[np.bool_] | None = None,
) -> MapScores:
    """Score a map: errors on observed cells, coverage of the visible ones, bound containment.

    Args:
        elevation_m, lower_m, upper_m: (rows, cols) fused layers, NaN = unobserved.
        truth_m: (rows, cols) true heights at the cell centres.
        visible: (rows, cols) cells the sensor could see (coverage denominator); default all cells.

    Returns:
        `MapScores`; errors are NaN when no cell was observed.

    Raises:
        ValueError: if the shapes differ.
    """
    shapes = {a.shape for a in (elevation_m, lower_m, upper_m, truth_m)}
    if visible is not None:
        shapes.add(visible.shape)
    if len(shapes) != 1:
        raise ValueError(f"score_map: layer shapes differ: {sorted(shapes)}")
    visible = np.ones(truth_m.shape, dtype=bool) if visible is None else visible.astype(bool)
    observed = np.isfinite(elevation_m) & np.isfinite(truth_m)
    n = int(np.count_nonzero(observed))
    n_visible = int(np.count_nonzero(visible))
    coverage = float(np.count_nonzero(observed & visible) / n_visible) if n_visible else float("nan")
    if n == 0:
        nan = float("nan")
        return MapScores(0, coverage, nan, nan, nan, nan, nan)
    err = elevation_m[observed] - truth_m[observed]
    inside = (lower_m[observed] <= truth_m[observed]) & (truth_m[observed] <= upper_m[observed])
    return MapScores(
        observed_cells=n,
        coverage=coverage,
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mae_m=float(np.mean(np.abs(err))),
        max_abs_error_m=float(np.max(np.abs(err))),
        bounds_containment=float(np.mean(inside)),
        mean_bound_width_m=float(np.mean(upper_m[observed] - lower_m[observed])),
    )
