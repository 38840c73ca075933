"""Dive-map benchmark: a long straight run of perfect measurements through the mapper with the dive map on.

    python benchmarks/dive_map_long_run.py [--km 1.0] [--check-m 40] [--json FILE]

The vehicle flies along +x at 8 cm a frame (0.4 m/s at 5 Hz) through the default 5 x 5 m window at 2 cm. Each
frame measures the lattice cells 0.5-1.0 m ahead across 4 m (25 x 200 = 5,000 points), each at its cell's
centre with a height that encodes the cell's lattice index (row * 1e-3 + column * 1e-7 m), so a cell filed
under the wrong index or position shows. Reports the wall time, the peak resident memory (`ru_maxrss`, the whole
process), the dive map's tiles (in memory, spilled), the largest height error over every cell of every tile,
and, over the first `--check-m` metres, whether the dive map equals a single window long enough to hold that
run (raw and fused layers, bit for bit, on the same cells). A benchmark, not a test: 1 km takes minutes.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time

import numpy as np

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_map import TILE_LAYERS
from reefmap.mapping.mapper import ElevationMapper

STEP_M = 0.08
RESOLUTION_M = 0.02
AHEAD_ROWS = (25, 50)  # 0.5-1.0 m ahead
COLUMNS = 200  # 4 m across
COVARIANCE = np.eye(6) * 1e-4  # constant: no motion update, so a big window and the dive map see the same cells


def _code(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return rows * 1e-3 + cols * 1e-7


def _frame_points(x_m: float) -> np.ndarray:
    """The frame's points: cells (i, j) of the lattice centred at (-(i + 0.5) res, -(j + 0.5) res), every map's."""
    row_here = int(np.floor(-x_m / RESOLUTION_M))
    rows = np.arange(row_here - AHEAD_ROWS[1], row_here - AHEAD_ROWS[0])
    cols = np.arange(-COLUMNS // 2, COLUMNS // 2)
    gi, gj = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
    return np.stack([-(gi + 0.5) * RESOLUTION_M, -(gj + 0.5) * RESOLUTION_M, _code(gi, gj)], axis=1)


def fly(mapper: ElevationMapper, frames: int) -> None:
    """`frames` frames of the straight run through `mapper`."""
    for k in range(frames):
        x = STEP_M * k
        points = _frame_points(x)
        pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [x, 0.0, 1.0]), COVARIANCE)
        mapper.process(k * 200_000_000, pose, points, np.full(len(points), 1e-4))


def worst_code_error_m(mapper: ElevationMapper) -> tuple[float, int]:
    """The largest |height - the cell's code| over every valid cell of every tile, and the cells checked."""
    dive = mapper.dive
    t = dive.tile_cells
    # the dive map's lattice counts from the window's first corner, the points' from the origin
    shift = np.rint(dive.first_corner_m / RESOLUTION_M).astype(int)
    worst, cells = 0.0, 0
    for key in dive.tile_keys:
        tile = dive.tile(key)
        li, lj = np.nonzero(np.isfinite(tile[TILE_LAYERS.index("elevation")]))
        code = _code(key[0] * t + li - shift[0], key[1] * t + lj - shift[1])
        error = tile[TILE_LAYERS.index("elevation"), li, lj] - code
        worst = max(worst, float(np.max(np.abs(error), initial=0.0)))
        cells += len(li)
    return worst, cells


def same_as_one_window(check_m: float) -> dict[str, object]:
    """The dive map of the first `check_m` metres against one window long enough for them (dive map off)."""
    frames = int(check_m / STEP_M)
    dive = ElevationMapper(MapConfig())
    fly(dive, frames)
    whole = ElevationMapper(MapConfig(length_m=(2 * check_m + 5.0, 5.0), dive_map=False))
    fly(whole, frames)
    result: dict[str, object] = {"check_m": check_m}
    for name, a, b in (("raw", dive.dive_raw()[0], whole.map.grid), ("fused", dive.fused_dive(), whole.fused())):
        va, vb = _cells(a), _cells(b)
        same_cells = va.keys() == vb.keys()
        result[f"{name}_same_cells"] = same_cells
        result[f"{name}_identical"] = same_cells and all(va[k] == vb[k] for k in va)
        result[f"{name}_cells"] = len(va)
    return result


def _cells(grid) -> dict[tuple[int, int], tuple[float, ...]]:
    x, y = grid.cell_positions()
    keys = zip(
        np.floor(x.ravel() / RESOLUTION_M).astype(int), np.floor(y.ravel() / RESOLUTION_M).astype(int), strict=True
    )
    values = np.stack([grid[name].ravel() for name in grid.layers], axis=1)
    return {k: tuple(v) for k, v in zip(keys, values, strict=True) if np.isfinite(v[0])}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--km", type=float, default=1.0, help="length of the run, km (default 1)")
    parser.add_argument("--check-m", type=float, default=40.0, help="metres compared with one big window")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    frames = int(args.km * 1000.0 / STEP_M)
    started = time.perf_counter()
    mapper = ElevationMapper(MapConfig())
    fly(mapper, frames)
    wall_s = time.perf_counter() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    worst, cells = worst_code_error_m(mapper)
    report = {
        "km": args.km,
        "frames": frames,
        "wall_s": round(wall_s, 1),
        "frames_per_s": round(frames / wall_s, 1),
        "peak_rss_mb": round(peak_mb, 1),
        "dive_map": mapper.dive.stats,
        "cells_checked": cells,
        "worst_code_error_m": worst,
        "window_position_m": mapper.map.grid.position_m.tolist(),
        "window_offset_cells": list(mapper.map.grid.offset_cells),
        **same_as_one_window(args.check_m),
    }
    mapper.dive.close()
    print(json.dumps(report, indent=2))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
