"""Dive-map benchmark: a long straight run of perfect measurements through the mapper with the dive map on.

    python benchmarks/dive_map_long_run.py [--km 1.0] [--heading-deg 0] [--check-m 40] [--write DIR] [--json FILE]

The vehicle flies along `--heading-deg` (0: +x) at 8 cm a frame (0.4 m/s at 5 Hz) through the default 5 x 5 m
window at 2 cm. Each frame measures the lattice cells whose centres lie 0.5-1.0 m ahead and within 2 m either
side (about 5,000 points), each at its cell's centre with a height that encodes the cell's lattice index
(row * 1e-3 + column * 1e-7 m), so a cell filed under the wrong index or position shows. Reports the wall time,
the peak resident memory (`ru_maxrss`, the whole process), the dive map's tiles (in memory, spilled), the largest
height error over every cell of every tile, and, over the first `--check-m` metres, whether the dive map equals
a single window large enough to hold that run (raw and fused layers, bit for bit, on the same cells; and the
whole dive fused tile by tile, `fused_tiles`, against the window's fusion). `--write DIR` then writes the whole
dive as `reefmap map` does for a dive too large or too empty for one grid (a tiled map.npz, then map.tif from
it; `reefmap.io.map_tiles`) and reports its time, size and the peak after it. A benchmark, not a test: 1 km takes
minutes.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

from reefmap.geometry.transform import PoseWithCovariance, Transform
from reefmap.io.map_export import write_geotiff_tiles
from reefmap.io.map_tiles import MapTiles, save_map_tiles_npz
from reefmap.mapping.config import MapConfig
from reefmap.mapping.dive_map import TILE_LAYERS
from reefmap.mapping.dive_tiles import fused_tiles, needs_tiles
from reefmap.mapping.mapper import ElevationMapper

STEP_M = 0.08
RESOLUTION_M = 0.02
AHEAD_M = (0.5, 1.0)
HALF_ACROSS_M = 2.0
COVARIANCE = np.eye(6) * 1e-4  # constant: no motion update, so a big window and the dive map see the same cells


def _code(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return rows * 1e-3 + cols * 1e-7


def _frame_points(position_m: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """The frame's points: the cells (i, j) of the lattice centred at (-(i + 0.5) res, -(j + 0.5) res) (every
    map's) that lie 0.5-1.0 m ahead of `position_m` along the unit `heading` and within 2 m either side."""
    side = np.array([-heading[1], heading[0]])
    corners = [position_m + a * heading + c * side for a in AHEAD_M for c in (-HALF_ACROSS_M, HALF_ACROSS_M)]
    low, high = np.min(corners, axis=0), np.max(corners, axis=0)
    rows = np.arange(int(np.floor(-high[0] / RESOLUTION_M)) - 1, int(np.ceil(-low[0] / RESOLUTION_M)) + 1)
    cols = np.arange(int(np.floor(-high[1] / RESOLUTION_M)) - 1, int(np.ceil(-low[1] / RESOLUTION_M)) + 1)
    gi, gj = (a.ravel() for a in np.meshgrid(rows, cols, indexing="ij"))
    centres = np.stack([-(gi + 0.5) * RESOLUTION_M, -(gj + 0.5) * RESOLUTION_M], axis=1)
    ahead, across = (centres - position_m) @ heading, (centres - position_m) @ side
    keep = (ahead >= AHEAD_M[0]) & (ahead < AHEAD_M[1]) & (np.abs(across) < HALF_ACROSS_M)
    return np.column_stack([centres[keep], _code(gi[keep], gj[keep])])


def fly(mapper: ElevationMapper, frames: int, heading_deg: float = 0.0) -> None:
    """`frames` frames of the straight run along `heading_deg` through `mapper`."""
    heading = np.array([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))])
    for k in range(frames):
        position = STEP_M * k * heading
        points = _frame_points(position, heading)
        pose = PoseWithCovariance(Transform.from_ypr(0.0, 0.0, 0.0, [*position, 1.0]), COVARIANCE)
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


def same_as_one_window(check_m: float, heading_deg: float) -> dict[str, object]:
    """The dive map of the first `check_m` metres against one window large enough for them (dive map off)."""
    frames = int(check_m / STEP_M)
    dive = ElevationMapper(MapConfig())
    fly(dive, frames, heading_deg)
    along = np.abs([np.cos(np.radians(heading_deg)), np.sin(np.radians(heading_deg))])
    whole = ElevationMapper(MapConfig(length_m=tuple(2 * check_m * along + 5.0), dive_map=False))
    fly(whole, frames, heading_deg)
    result: dict[str, object] = {"check_m": check_m, "tiled_layout": needs_tiles(dive.dive, dive.map)}
    tiled = _tiled_cells(fused_tiles(dive.dive, dive.map))
    for name, a, b in (
        ("raw", _cells(dive.dive_raw()[0]), _cells(whole.map.grid)),
        ("fused", _cells(dive.fused_dive()), _cells(whole.fused())),
        ("fused_tiles", tiled, _cells(whole.fused())),
    ):
        same_cells = a.keys() == b.keys()
        result[f"{name}_same_cells"] = same_cells
        result[f"{name}_identical"] = same_cells and all(a[k] == b[k] for k in a)
        result[f"{name}_cells"] = len(a)
    return result


def _tiled_cells(tiles) -> dict[tuple[int, int], tuple[float, ...]]:
    cells: dict[tuple[int, int], tuple[float, ...]] = {}
    for tile in tiles:
        cells.update(_cells(tile.fused))
    return cells


def write_tiled(mapper: ElevationMapper, folder: Path) -> dict[str, object]:
    """The whole dive written tile by tile (map.npz, then map.tif from it); time, sizes, peak after."""
    folder.mkdir(parents=True, exist_ok=True)
    dive = mapper.dive
    started = time.perf_counter()
    lattice = (dive.first_corner_m, dive.resolution_m, dive.tile_cells)
    archive, tiles = save_map_tiles_npz(
        folder / "map.npz", fused_tiles(dive, mapper.map), *lattice, extent_cells=dive.extent_cells(mapper.map)
    )
    npz_s = time.perf_counter() - started
    with MapTiles(archive) as back:
        write_geotiff_tiles(back, folder / "map.tif")
        rows, cols = back.extent_cells()[2:]
    return {
        "tiles_written": tiles,
        "box_cells": [rows, cols],
        "npz_s": round(npz_s, 1),
        "tif_s": round(time.perf_counter() - started - npz_s, 1),
        "npz_mb": round((folder / "map.npz").stat().st_size / 2**20, 1),
        "tif_mb": round((folder / "map.tif").stat().st_size / 2**20, 1),
        "peak_rss_after_write_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }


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
    parser.add_argument("--heading-deg", type=float, default=0.0, help="direction of the run from +x (default 0)")
    parser.add_argument("--write", help="also write the whole dive tile by tile into this folder")
    parser.add_argument("--check-m", type=float, default=40.0, help="metres compared with one big window")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args(argv)
    frames = int(args.km * 1000.0 / STEP_M)
    started = time.perf_counter()
    mapper = ElevationMapper(MapConfig())
    fly(mapper, frames, args.heading_deg)
    wall_s = time.perf_counter() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    worst, cells = worst_code_error_m(mapper)
    report = {
        "km": args.km,
        "heading_deg": args.heading_deg,
        "frames": frames,
        "wall_s": round(wall_s, 1),
        "frames_per_s": round(frames / wall_s, 1),
        "peak_rss_mb": round(peak_mb, 1),
        "dive_map": mapper.dive.stats,
        "cells_checked": cells,
        "worst_code_error_m": worst,
        "window_position_m": mapper.map.grid.position_m.tolist(),
        "window_offset_cells": list(mapper.map.grid.offset_cells),
    }
    if args.write:
        report["written"] = write_tiled(mapper, Path(args.write))
    mapper.dive.close()
    report.update(same_as_one_window(args.check_m, args.heading_deg))
    print(json.dumps(report, indent=2))
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(report, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
