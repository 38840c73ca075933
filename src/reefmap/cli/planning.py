"""`reefmap clearance`: a path's clearance above a map's upper bound (`reefmap.planning.clearance`)."""

from __future__ import annotations

import argparse
import csv
import io
import math
from contextlib import ExitStack
from pathlib import Path

import numpy as np

from reefmap.cli.commands import CommandGroups
from reefmap.cli.mapping import load_dataset_truth, load_fused_map, score_dataset_truth, whole_tiled_map
from reefmap.io.atomic import write_atomic, write_json
from reefmap.io.map_archive import save_map_npz
from reefmap.io.map_export import GeoOrigin, write_keep_out_tiles
from reefmap.io.map_tiles import MapTiles, is_tiled_archive
from reefmap.io.output_folder import check_separate, staged_output
from reefmap.io.path_file import read_path_csv
from reefmap.mapping.grid import GridMap
from reefmap.planning.clearance import PathClearance, blocked_path_clearance, map_keep_out, map_path_clearance
from reefmap.viz.clearance_figure import plot_clearance

__all__ = ["run_clearance"]


def run_clearance(map_dir: str, path_csv: str, radius_m: float, out_dir: str, truth_dir: str | None = None) -> dict:
    """Clearance of a path above a map folder's fused upper bound; writes clearance.csv, metrics.json,
    keep_out.npz and clearance.png into `out_dir`. A tiled dive too large to read as one grid is read around
    the path, part by part (`blocked_path_clearance`), its keep-out written tile by tile as keep_out.tif
    (`write_keep_out_tiles`), and it has no true clearance.

    Args:
        map_dir: a folder with map.npz (`reefmap map`, `reefmap demo`, an experiment's folder).
        path_csv: the path, columns x, y, z in the map frame (metres), or lat_deg, lon_deg, depth_m for a map
            made from a geodetic pose log (`reefmap.io.path_file.read_path_csv`).
        radius_m: the vehicle's horizontal radius, metres.
        out_dir: output folder (replaced as a whole).
        truth_dir: a simulated dataset folder (truth.npz, poses.csv) of the same dive: adds the true clearance.

    Returns:
        The metrics (`min_clearance_m`, `unknown_fraction`, and with truth `min_true_clearance_m`).

    Raises:
        ValueError: missing or corrupt inputs, a map without a fused upper bound, a bad path or radius.
    """
    check_separate(out_dir, map_dir, path_csv, truth_dir)
    with ExitStack() as stack:  # a tiled dive's archive stays open for its keep-out
        map_path, fused, tiles, metadata = _open_map(map_dir, stack)
        if tiles is not None and truth_dir is not None:
            raise ValueError(f"--truth: {map_path} is a tiled dive too large to read as one grid (no true clearance)")
        return _clearance(map_path, fused, tiles, metadata, path_csv, radius_m, Path(out_dir), truth_dir)


def _clearance(
    map_path: Path,
    fused: GridMap | None,
    tiles: MapTiles | None,
    metadata: dict,
    path_csv: str,
    radius_m: float,
    out: Path,
    truth_dir: str | None,
) -> dict:
    """`run_clearance` on an opened map: the fused map, or a tiled dive's tiles read part by part."""
    origin = _geodetic_origin(metadata, map_path)
    path, geodetic = read_path_csv(path_csv, origin)

    def clearance_of(radius: float, layer: str = "upper_bound") -> PathClearance:
        if fused is not None:
            return map_path_clearance(fused, path, radius, layer)
        return blocked_path_clearance(path, radius, tiles.fused_around, layer)

    result = clearance_of(radius_m)
    section = {layer: clearance_of(0.0, layer).highest_m for layer in _SECTION_LAYERS}
    metrics: dict = {
        "min_clearance_m": result.min_clearance_m,
        "unknown_fraction": result.unknown_fraction,
        "waypoints": len(path),
        "radius_m": float(radius_m),
        "map": str(map_path),
        "path": str(path_csv),
        "path_columns": "lat_deg, lon_deg, depth_m" if geodetic else "x, y, z",
    }
    if geodetic:
        metrics["geodetic_origin_deg"] = list(origin)
    truth_clearance = truth_under = None
    if truth_dir is not None:
        truth_clearance, truth_under = _true_clearance(fused, truth_dir, metadata, path, radius_m)
        metrics["truth"] = str(truth_dir)
        metrics["min_true_clearance_m"] = truth_clearance.min_clearance_m
    keep = None
    if fused is not None:
        keep = fused.empty_like(["keep_out"])
        keep["keep_out"][...] = map_keep_out(fused, radius_m)
    metrics["keep_out"] = "keep_out.npz" if fused is not None else "keep_out.tif"
    with staged_output(out) as work:
        _write_csv(work / "clearance.csv", path, result, truth_clearance)
        write_json(work / "metrics.json", metrics)
        if keep is not None:
            save_map_npz({"keep_out": keep}, work / "keep_out.npz", {"radius_m": float(radius_m), "map": str(map_path)})
        else:
            geo = GeoOrigin.tangent_plane(*origin) if origin is not None else None
            write_keep_out_tiles(tiles, radius_m, work / "keep_out.tif", geo)
        plot_clearance(
            path, section, result.highest_m, radius_m, work / "clearance.png", truth_m=truth_under, title=str(path_csv)
        )
    print(
        f"reefmap clearance: {len(path)} waypoints, radius {radius_m:.2f} m: min clearance "
        f"{_metres(metrics['min_clearance_m'])}, unknown {metrics['unknown_fraction']:.1%}"
        + (f", true min clearance {_metres(metrics['min_true_clearance_m'])}" if truth_dir else "")
        + f" -> {out}/clearance.csv"
    )
    return metrics


_SECTION_LAYERS = ("elevation", "lower_bound", "upper_bound")


def _open_map(map_dir: str, stack: ExitStack) -> tuple[Path, GridMap | None, MapTiles | None, dict]:
    """(map.npz's path, its fused map, None, metadata), or for a tiled dive too large to read as one grid
    (path, None, its tiles, open until `stack` closes, metadata): its clearance is then found part by part.

    Raises:
        ValueError: a missing or corrupt map.
    """
    map_path = Path(map_dir) / "map.npz"
    if map_path.exists() and is_tiled_archive(map_path):
        tiles = stack.enter_context(MapTiles(map_path))
        try:
            return map_path, whole_tiled_map(tiles), None, tiles.metadata
        except ValueError:
            return map_path, None, tiles, tiles.metadata
    map_path, fused, metadata = load_fused_map(map_dir)
    return map_path, fused, None, metadata


def _geodetic_origin(metadata: dict, map_path: Path) -> tuple[float, float] | None:
    """The WGS84 origin of a map made from a geodetic pose log (its log's first row), else None.

    Raises:
        ValueError: an origin in the metadata that is not two finite numbers, naming the map file.
    """
    summary = metadata.get("summary")
    report = summary.get("input_report") if isinstance(summary, dict) else None
    log = report.get("pose_log") if isinstance(report, dict) else None
    origin = log.get("geodetic_origin_deg") if isinstance(log, dict) else None
    if origin is None:
        return None
    try:
        lat, lon = (float(v) for v in origin)
    except (TypeError, ValueError):
        lat = lon = math.nan
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise ValueError(f"{map_path}: its geodetic_origin_deg is not two finite numbers ({origin!r})")
    return lat, lon


def _metres(value: float | None) -> str:
    return "unknown" if value is None else f"{value:.3f} m"


def _true_clearance(fused: GridMap, truth_dir: str, metadata: dict, path: np.ndarray, radius_m: float):
    """(`PathClearance` of the true terrain, (N,) true height under each waypoint), on the map's cells."""
    _, grid_truth = score_dataset_truth(fused, load_dataset_truth(truth_dir), metadata.get("first_frame"))
    clearance = map_path_clearance(fused, path, radius_m, values_m=grid_truth.height_m)
    under = map_path_clearance(fused, path, 0.0, values_m=grid_truth.height_m).highest_m
    return clearance, under


def _write_csv(target: Path, path: np.ndarray, result: PathClearance, truth: PathClearance | None) -> None:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    header = ["x", "y", "z", "clearance_m", "known", "known_fraction"]
    writer.writerow(header + (["true_clearance_m"] if truth is not None else []))
    for i, (x, y, z) in enumerate(path):
        row = [f"{x:.4f}", f"{y:.4f}", f"{z:.4f}", _cell(result.clearance_m[i]), int(result.known[i])]
        row.append(f"{result.known_fraction[i]:.3f}")
        if truth is not None:
            row.append(_cell(truth.clearance_m[i]))
        writer.writerow(row)
    write_atomic(target, lambda handle: handle.write(text.getvalue().encode("utf-8")))


def _cell(value: float) -> str:
    return "" if not math.isfinite(value) else f"{value:.4f}"


def register(groups: CommandGroups) -> None:
    """`reefmap clearance`."""
    parser = groups.top.add_parser(
        "clearance",
        help="a path's clearance above a map's upper bound",
        description="Per waypoint the height above the highest upper bound within the vehicle's radius "
        "(unknown where no cell was observed); clearance.csv, metrics.json, keep_out.npz and a figure.",
    )
    parser.add_argument("map_dir", help="folder with map.npz (from `reefmap map`)")
    parser.add_argument("--path", required=True, help="CSV with columns x, y, z: waypoints in the map frame, metres")
    parser.add_argument("--radius", type=float, required=True, help="vehicle radius, metres")
    parser.add_argument("--out", required=True, help="output folder")
    parser.add_argument("--truth", help="simulated dataset folder of the same dive: adds the true clearance")
    parser.set_defaults(handler=_handle)


def _handle(args: argparse.Namespace) -> None:
    run_clearance(args.map_dir, args.path, args.radius, args.out, args.truth)
