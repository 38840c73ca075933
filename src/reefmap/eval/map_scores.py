"""Map-versus-truth scores over the cells a map observed (docs/architecture.md §8 keys, the subset defined so far)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

# The error a close-proximity pilot can use (0.25-1 m from the reef): the useful-coverage tolerance, metres.
USEFUL_ERROR_M = 0.10

__all__ = ["USEFUL_ERROR_M", "MapScores", "experiment_scores", "line_scores", "relief_gain", "score_map"]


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
    useful_coverage: float
    """Share of the visible cells that the map observed within USEFUL_ERROR_M of the truth, with the truth
    inside its bounds: what a pilot can fly on."""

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
        return MapScores(0, coverage, nan, nan, nan, nan, nan, 0.0 if n_visible else nan)
    err = elevation_m[observed] - truth_m[observed]
    inside = (lower_m[observed] <= truth_m[observed]) & (truth_m[observed] <= upper_m[observed])
    useful = np.zeros(truth_m.shape, dtype=bool)
    useful[observed] = inside & (np.abs(err) <= USEFUL_ERROR_M)
    return MapScores(
        observed_cells=n,
        coverage=coverage,
        rmse_m=float(np.sqrt(np.mean(err**2))),
        mae_m=float(np.mean(np.abs(err))),
        max_abs_error_m=float(np.max(np.abs(err))),
        bounds_containment=float(np.mean(inside)),
        mean_bound_width_m=float(np.mean(upper_m[observed] - lower_m[observed])),
        useful_coverage=float(np.count_nonzero(useful & visible) / n_visible) if n_visible else float("nan"),
    )


def _line_cells(y_m: NDArray[np.float64], line_y_m: float, resolution_m: float) -> NDArray[np.bool_]:
    """Cells whose centre lies within half a cell of the line y = line_y_m."""
    return np.abs(y_m - line_y_m) <= 0.5 * resolution_m + 1e-9


def line_scores(
    elevation_m: NDArray[np.float64],
    lower_m: NDArray[np.float64],
    upper_m: NDArray[np.float64],
    truth_m: NDArray[np.float64],
    on_line: NDArray[np.bool_],
) -> dict[str, float | int]:
    """Max |error| and bound containment over the observed cells of a line (a cross section).

    Returns:
        {"cells": observed cells on the line, "max_abs_error_m", "bounds_containment"} (NaN when none).
    """
    line = score_map(elevation_m[on_line], lower_m[on_line], upper_m[on_line], truth_m[on_line])
    return {
        "cells": line.observed_cells,
        "max_abs_error_m": line.max_abs_error_m,
        "bounds_containment": line.bounds_containment,
    }


def relief_gain(elevation_m: NDArray[np.float64], truth_m: NDArray[np.float64]) -> float:
    """How much of the true relief a map reproduces: the least-squares slope of its heights on the true ones
    over the cells where both are finite (1: the relief in full; 0: a flat map at any height; it ignores a
    constant offset, which the error scores catch).

    Args:
        elevation_m, truth_m: same-shape arrays of map and true heights, metres (NaN = unobserved).

    Returns:
        The slope, or NaN with fewer than 3 such cells or a flat truth (no relief to reproduce).

    Raises:
        ValueError: if the shapes differ.
    """
    elevation, truth = np.asarray(elevation_m, dtype=np.float64), np.asarray(truth_m, dtype=np.float64)
    if elevation.shape != truth.shape:
        raise ValueError(f"relief_gain: elevation {elevation.shape} and truth {truth.shape} differ")
    both = np.isfinite(elevation) & np.isfinite(truth)
    if np.count_nonzero(both) < 3:
        return float("nan")
    truth, elevation = truth[both], elevation[both]
    true_relief = truth - truth.mean()
    spread = float(np.dot(true_relief, true_relief))
    # a truth flat to well below a millimetre over the line has no relief to reproduce
    if spread <= 1e-8 * true_relief.size:
        return float("nan")
    return float(np.dot(true_relief, elevation - elevation.mean()) / spread)


def experiment_scores(
    elevation_m: NDArray[np.float64],
    lower_m: NDArray[np.float64],
    upper_m: NDArray[np.float64],
    truth_m: NDArray[np.float64],
    visible: NDArray[np.bool_],
    y_m: NDArray[np.float64],
    resolution_m: float,
    cross_sections_y_m: tuple[float, ...] = (0.0, 0.5, 1.0),
    x_m: NDArray[np.float64] | None = None,
    transect_x_range_m: tuple[float, float] | None = None,
) -> dict[str, object]:
    """The docs/architecture.md §8 map metrics: whole-map scores, the transect line y = 0, and cross sections.

    The transect and the cross sections span the flown part of the line (`transect_x_range_m`, the path's
    start and end x) when given: as in the paper's figures, x = 0 to 12 m. Cells seen beyond the path's end,
    only ever from afar, count in the whole-map scores.

    Args:
        elevation_m, lower_m, upper_m: (rows, cols) fused layers, NaN = unobserved.
        truth_m: (rows, cols) true heights, map frame.
        visible: (rows, cols) cells the camera could see.
        y_m: (rows, cols) cell-centre y, metres, map frame.
        resolution_m: cell size, metres.
        cross_sections_y_m: the lines y = const to report.
        x_m: (rows, cols) cell-centre x, metres (needed with `transect_x_range_m`).
        transect_x_range_m: (x_start, x_end) of the flown transect, metres; None: the whole line.

    Returns:
        dict with the keys of `MapScores`, `transect_max_abs_error_m`, `transect_bounds_containment`,
        `transect_cells`, `transect_relief_gain` (`relief_gain` on the transect's cells) and `cross_sections`
        ({"y=0.0": line_scores, ...}).

    Raises:
        ValueError: if the shapes differ.
    """
    if y_m.shape != truth_m.shape:
        raise ValueError(f"experiment_scores: y_m shape {y_m.shape} differs from the layers' {truth_m.shape}")
    scores = score_map(elevation_m, lower_m, upper_m, truth_m, visible).as_dict()
    layers = (elevation_m, lower_m, upper_m, truth_m)
    span = np.ones(truth_m.shape, dtype=bool)
    if transect_x_range_m is not None:
        if x_m is None or x_m.shape != truth_m.shape:
            raise ValueError("experiment_scores: transect_x_range_m needs x_m of the layers' shape")
        x_start, x_end = sorted(transect_x_range_m)
        span = (x_m >= x_start) & (x_m <= x_end)
    on_transect = _line_cells(y_m, 0.0, resolution_m) & span
    transect = line_scores(*layers, on_transect)
    sections = {
        f"y={y:.1f}": line_scores(*layers, _line_cells(y_m, y, resolution_m) & span) for y in cross_sections_y_m
    }
    return {
        **scores,
        "transect_max_abs_error_m": transect["max_abs_error_m"],
        "transect_bounds_containment": transect["bounds_containment"],
        "transect_cells": transect["cells"],
        "transect_relief_gain": relief_gain(elevation_m[on_transect], truth_m[on_transect]),
        "cross_sections": sections,
    }
