"""Map archives: every layer of a `GridMap` plus its geometry in one `.npz`."""

from __future__ import annotations

import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from reefmap.io.atomic import write_atomic
from reefmap.mapping.grid import GridMap

__all__ = ["load_map_npz", "save_map_npz"]

_FORMAT = "reefmap.map.v1"


def save_map_npz(grids: dict[str, GridMap], path: str | os.PathLike, metadata: dict[str, Any] | None = None) -> Path:
    """Save maps to `.npz`: layers as `<prefix>/<layer>` in buffer order, geometry and metadata as JSON.

    Args:
        grids: e.g. {"raw": elevation_map.grid, "fused": fused}; all must share one geometry.
        path: output file.
        metadata: extra JSON-serialisable values (frame, stamps, config).

    Raises:
        ValueError: empty input or grids of different geometry.
        OSError: if the file cannot be written.
    """
    if not grids:
        raise ValueError("save_map_npz: no grids given")
    first = next(iter(grids.values()))
    for name, grid in grids.items():
        if grid.size != first.size or grid.start_index != first.start_index or grid.resolution_m != first.resolution_m:
            raise ValueError(f"save_map_npz: grid {name!r} differs in geometry from the first")
    geometry = {
        "format": _FORMAT,
        "size": list(first.size),
        "resolution_m": first.resolution_m,
        "position_m": first.position_m.tolist(),
        "start_index": list(first.start_index),
        "layers": {name: list(grid.layers) for name, grid in grids.items()},
        "metadata": metadata or {},
    }
    arrays = {f"{name}/{layer}": grid[layer] for name, grid in grids.items() for layer in grid.layers}
    arrays["geometry_json"] = np.array(json.dumps(geometry))
    return write_atomic(path, lambda handle: np.savez_compressed(handle, **arrays))


def load_map_npz(path: str | os.PathLike) -> tuple[dict[str, GridMap], dict[str, Any]]:
    """Load maps written by `save_map_npz`.

    Returns:
        ({prefix: GridMap}, metadata).

    Raises:
        ValueError: missing, corrupt or foreign files, naming the path.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as data:
            geometry = json.loads(str(data["geometry_json"]))
            if geometry.get("format") != _FORMAT:
                raise ValueError(f"{p}: not a reefmap map archive (format {geometry.get('format')!r})")
            grids = {}
            for name, layers in geometry["layers"].items():
                size = tuple(geometry["size"])
                res = float(geometry["resolution_m"])
                grid = GridMap((size[0] * res, size[1] * res), res, tuple(geometry["position_m"]), layers)
                grid.set_start_index(tuple(geometry["start_index"]))
                for layer in layers:
                    grid[layer][...] = data[f"{name}/{layer}"]
                grids[name] = grid
    except FileNotFoundError as exc:
        raise ValueError(f"{p}: map archive not found") from exc
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError, EOFError) as exc:
        raise ValueError(f"{p}: corrupt map archive ({exc})") from exc
    return grids, geometry["metadata"]
